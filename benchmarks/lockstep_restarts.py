"""The lockstep protocol with plain replies under random policy restarts, without any transport.

    python benchmarks/lockstep_restarts.py [RUNS]

Each run is one 30-step episode on a fake clock. Up to three times the policy dies (what it heard is
never answered); the next one hears the copies from a random moment on (0-3 s later), starts to spin a
random time after that (0-2 s: a backlog of heard copies), then answers every copy it heard, in order,
each a random 0-LATENCY s after the later of its arrival and the previous answer; a share LOSS of the
answers is lost on the way. For each (LOSS, LATENCY) it prints how many runs stepped a state with the
answer to another state (the protocol's one real failure: the answer to state s stepping s + 1), how
many did not finish in 300 s, and the episode's mean and worst duration (30 steps take about 0.3 s
without restarts; each restart adds the dead time and up to two reply_timeouts).
"""
from __future__ import annotations

import random
import sys

from snce_nav.ros.lockstep import LockstepProtocol
from snce_nav.sim.episode import Outcome

REPLY_TIMEOUT = 0.5
LENGTH = 30
TICK = 0.01


def one_run(seed: int, loss: float, latency: float) -> tuple[bool, list[tuple[int, int]], float]:
    """(finished, (state, state its answer was to) of every step, episode duration in s); tests/test_lockstep.py
    runs it too."""
    rng = random.Random(seed)
    now, step, sent, steps, ended = 0.0, [0], [], [], []

    def advance(action):
        steps.append((step[0], action))
        step[0] += 1
        return Outcome.SUCCESS if step[0] >= LENGTH else Outcome.RUNNING

    p = LockstepProtocol(clock=lambda: now, start=lambda phase, s: None, publish=lambda: sent.append(step[0]),
                         advance=advance, end=ended.append, reply_timeout=REPLY_TIMEOUT, abort_after=0.0)
    p.request_reset("test", 1)
    heard, due, spin_at, dies_at, restarts = 0, [], 0.0, rng.randrange(1, 25), 0
    while not ended and now < 300.0:
        if restarts < 3 and len(steps) >= dies_at:  # the policy dies; the next one hears from hears_at on
            restarts += 1
            due.clear()
            hears_at = now + rng.uniform(0.0, 3.0)
            spin_at = hears_at + rng.uniform(0.0, 2.0)
            while now < hears_at:
                now += TICK
                p.poll()
            heard = len(sent)
            dies_at = len(steps) + rng.randrange(1, 10)
        while heard < len(sent):  # every heard copy answered, in order, once the policy spins
            last = due[-1][0] if due else 0.0
            due.append((max(now, spin_at, last) + rng.uniform(0.0, latency), sent[heard]))
            heard += 1
        while due and due[0][0] <= now:
            answer = due.pop(0)[1]
            if rng.random() >= loss:
                p.on_reply(answer)
        now += TICK
        p.poll()
    return ended == [Outcome.SUCCESS], steps, now


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    print(f"{runs} runs per setting, reply_timeout {REPLY_TIMEOUT} s, {LENGTH} steps, up to 3 restarts")
    for loss, latency in ((0.0, 0.1), (0.05, 0.1), (0.0, 0.2), (0.05, 0.05)):
        results = [one_run(seed, loss, latency) for seed in range(runs)]
        wrong = sum(1 for _, steps, _ in results if any(s != answered for s, answered in steps))
        unfinished = sum(1 for done, _, _ in results if not done)
        times = [t for _, _, t in results]
        print(f"loss {loss:.2f}, latency <= {latency:.2f} s: {wrong} runs with a state stepped by another's answer, "
              f"{unfinished} unfinished, duration mean {sum(times) / len(times):.2f} s, max {max(times):.2f} s")


if __name__ == "__main__":
    main()
