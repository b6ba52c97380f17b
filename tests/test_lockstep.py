"""The lockstep protocol (snce_nav.ros.lockstep) without any transport: a fake clock, a recording simulator
and a scripted policy. State -> exactly one reply -> step; start-up gate; the reset handshake; re-publish of
an unanswered state; matching plain and stamped replies when copies were re-published; ABORTED."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from snce_nav.ros.lockstep import LockstepProtocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import lockstep_restarts  # noqa: E402  (the random-restart model, shared with the benchmark)
from snce_nav.sim.episode import Outcome


class World:
    """A simulator whose episodes last ``length`` steps, a clock, and the list of everything published."""

    def __init__(self, length: int = 3, **kwargs) -> None:
        self.now = 0.0
        self.length = length
        self.step_no = 0
        self.episode = -1
        self.sent: list[tuple[int, int]] = []  # (episode, step) of every published state, copies included
        self.actions: list[tuple[int, int, object]] = []  # (episode, step, action) of every executed step
        self.ended: list[tuple[int, Outcome]] = []
        self.is_ready = True
        self.warnings: list[str] = []
        self.p = LockstepProtocol(clock=lambda: self.now, start=self.start, publish=self.publish,
                                  advance=self.advance, end=lambda o: self.ended.append((self.episode, o)),
                                  ready=lambda: self.is_ready,
                                  warn=self.warnings.append, **kwargs)

    def start(self, phase, seed):
        self.episode += 1
        self.step_no = 0

    def publish(self):
        self.sent.append((self.episode, self.step_no))

    def advance(self, action):
        self.actions.append((self.episode, self.step_no, action))
        self.step_no += 1
        return Outcome.SUCCESS if self.step_no >= self.length else Outcome.RUNNING

    def wait(self, seconds: float, tick: float = 0.02) -> None:
        end = self.now + seconds
        while self.now < end - 1e-12:
            self.now = min(end, self.now + tick)
            self.p.poll()

    @property
    def current(self) -> tuple[int, int]:
        return self.episode, self.step_no


def test_every_state_gets_one_reply_which_steps_it_and_a_reset_waits_for_the_last_reply():
    w = World(length=2)
    w.p.request_reset("test", 7)
    assert w.sent == [(0, 0)]
    assert w.p.on_reply("a0") and w.sent == [(0, 0), (0, 1)]
    assert w.p.on_reply("a1")  # the final step: state (0, 2) goes out, the episode ends
    assert w.sent[-1] == (0, 2) and w.ended == [(0, Outcome.SUCCESS)]
    assert not w.p.on_reply("reply to the final state")  # steps nothing
    assert not w.p.on_reply("unsolicited")  # nothing awaits a reply
    w.p.request_reset("test", 8)  # the final state was answered: the reset goes ahead at once
    assert w.sent[-1] == (1, 0)
    assert [a for _, _, a in w.actions] == ["a0", "a1"] and w.p.ignored == 1  # the unsolicited one


def test_a_reset_waits_for_the_reply_to_the_last_state_or_reply_timeout():
    w = World(length=1, reply_timeout=0.5)
    w.p.request_reset("test", 1)
    w.p.on_reply("a0")  # episode 0 ends; its final state awaits a reply
    w.p.request_reset("test", 2)
    assert w.episode == 0  # waiting for the reply to the final state
    w.p.on_reply("late reply to the final state")
    assert w.sent[-1] == (1, 0) and len(w.actions) == 1  # consumed, it stepped nothing
    w.p.on_reply("a0 of episode 1")
    w.p.request_reset("test", 3)
    w.wait(0.4)
    assert w.episode == 1
    w.wait(0.2)  # reply_timeout passed: the reset goes ahead
    assert w.sent[-1] == (2, 0)


def test_start_up_waits_until_the_policy_is_ready():
    w = World()
    w.is_ready = False
    w.p.request_reset("test", 1)
    w.wait(5.0)
    assert w.sent == [] and w.ended == []
    w.is_ready = True
    w.wait(0.05)
    assert w.sent == [(0, 0)]


def test_a_state_without_reply_is_published_again_every_reply_timeout_and_stepped_once():
    w = World(length=5, reply_timeout=0.5)
    w.p.request_reset("test", 1)
    w.wait(1.3)  # the state got lost (e.g. it went out before the policy's subscription matched)
    assert w.sent == [(0, 0)] * 3 and w.p.republished == 2 and w.warnings
    w.wait(0.25)  # the policy came; it hears the 4th copy
    assert w.sent == [(0, 0)] * 4
    assert w.p.on_reply("r")  # its answer goes to the oldest copy, of the same state: the step is right
    assert w.actions == [(0, 0, "r")] and w.sent[-1] == (0, 1)
    assert not w.p.on_reply("r1")  # taken by a lost copy of state 0
    w.wait(0.55)  # state 1 times out: an old copy took a reply, so the lost copies are written off
    assert w.p.written_off == 3 and w.sent[-1] == (0, 1)  # two lost copies and the first of state 1
    assert w.p.on_reply("r1 again") and w.actions[-1] == (0, 1, "r1 again")


def test_a_slow_policy_that_answers_every_copy_never_has_a_copy_taken_for_the_next_state():
    w = World(length=5, reply_timeout=0.5)
    w.p.request_reset("test", 1)
    w.wait(0.55)  # the policy is slow: state 0 goes out twice, the policy answers both, in order
    assert w.sent == [(0, 0), (0, 0)]
    assert w.p.on_reply("answer to copy 1")
    assert w.sent[-1] == (0, 1)
    assert not w.p.on_reply("answer to copy 2")  # the late answer to the old copy: ignored
    assert w.p.on_reply("answer to state 1")
    assert [(s, a) for _, s, a in w.actions] == [(0, "answer to copy 1"), (1, "answer to state 1")]


def test_a_restarted_policy_resumes_the_episode():
    w = World(length=10, reply_timeout=0.5, abort_after=30.0)
    w.p.request_reset("test", 1)
    w.p.on_reply("a0")
    w.p.on_reply("a1")
    assert w.current == (0, 2)
    # the policy dies holding state 2; 3 s later a new one is up
    w.wait(3.5)
    assert w.p.on_reply("new policy, state 2")  # it answers the copy it got
    assert w.actions[-1] == (0, 2, "new policy, state 2") and w.current == (0, 3)
    # the dead policy's copies are written off at the next timeout at the latest; then every reply steps
    for k in range(3, 9):
        if not w.p.on_reply(f"s{k}"):
            w.wait(0.5)
            assert w.p.on_reply(f"s{k}")
    assert [s for _, s, _ in w.actions] == list(range(9)) and w.ended == []


class Policy:
    """A plain-reply policy on the fake wire: it hears the copies published from ``hears_from`` on, queues
    them while it is not yet spinning, then answers each queued copy in order with the state it carried."""

    def __init__(self, world: World, hears_from: int) -> None:
        self.w, self.heard = world, hears_from  # index into world.sent of the next copy it will hear
        self.queue: list[tuple[int, int]] = []

    def hear(self) -> None:
        self.queue += self.w.sent[self.heard:]
        self.heard = len(self.w.sent)

    def answer_all(self) -> None:
        self.hear()
        while self.queue:
            self.w.p.on_reply(self.queue.pop(0))
            self.hear()


def test_a_restarted_policy_with_a_backlog_never_answers_one_state_with_another():
    # The new policy answers only once it spins, after a copy it heard timed out: it answers both copies of
    # state 1 it heard, late and in a burst, and nothing in between may be taken for a later state.
    w = World(length=12, reply_timeout=0.5, abort_after=30.0)
    w.p.request_reset("test", 1)
    w.p.on_reply((0, 0))
    w.wait(3.0)  # the policy died holding state 1
    new = Policy(w, hears_from=len(w.sent))
    w.wait(0.5)  # the new policy hears this copy, and those after it
    w.wait(0.5)  # the copy times out and is published again: both copies of state 1 wait in the policy's queue
    assert len(new.queue) + len(w.sent) - new.heard == 2
    for _ in range(40):
        new.answer_all()
        w.wait(0.1)
    assert w.actions == [(0, k, (0, k)) for k in range(12)] and w.ended == [(0, Outcome.SUCCESS)]


@pytest.mark.parametrize("seed", range(40))
def test_plain_replies_never_step_a_state_with_the_answer_to_another(seed):
    # benchmarks/lockstep_restarts.py's random restarts: the policy dies at a random step; the next one hears
    # the copies from a random moment on, spins a random time later (a backlog of heard copies), then
    # answers each copy in order, up to 0.2 s apart. Every step must be taken with the answer to that very
    # state. (At this latency the rules before, which cleared the FIFO in the middle of a burst, fail 3 of
    # these 40 seeds.)
    finished, steps, duration = lockstep_restarts.one_run(seed, loss=0.0, latency=0.2)
    assert finished and duration < 120.0, (duration, steps[-3:])
    assert steps == [(k, k) for k in range(lockstep_restarts.LENGTH)] and lockstep_restarts.LENGTH == 30


def test_a_lost_reply_costs_at_most_two_timeouts_then_the_steps_go_on():
    w = World(length=20, reply_timeout=0.5)
    w.p.request_reset("test", 1)
    w.wait(0.5)  # the reply to copy 1 got lost; copy 2 goes out, same peers (nothing says copy 1 is lost)
    assert w.p.on_reply("answer to copy 2") and w.current == (0, 1)
    lost = 0
    for k in range(1, 6):
        while not w.p.on_reply(f"s{k}"):
            lost += 1
            w.wait(0.5)
    assert lost <= 1 and [s for _, s, _ in w.actions] == list(range(6))


def test_stamped_replies_are_matched_exactly():
    w = World(length=2, reply_timeout=0.5, stamped=True)
    w.p.request_reset("test", 1)
    w.wait(0.55)  # two copies of state 0
    assert not w.p.on_reply("other stamp", matches=False)
    assert w.p.on_reply("copy 1", matches=True)
    assert not w.p.on_reply("copy 2", matches=False)  # carries state 0's stamp, the current is state 1
    assert w.p.on_reply("state 1", matches=True)
    assert [(s, a) for _, s, a in w.actions] == [(0, "copy 1"), (1, "state 1")]
    assert w.ended == [(0, Outcome.SUCCESS)] and not w.p.on_reply("reply to the final state", matches=True)
    assert not w.p.on_reply("its duplicate", matches=True)  # answered already
    assert len(w.actions) == 2


def test_no_reply_for_abort_after_ends_the_episode_aborted_and_the_next_one_can_start():
    w = World(length=10, reply_timeout=0.5, abort_after=3.0)
    w.p.request_reset("test", 1)
    w.p.on_reply("a0")
    w.wait(2.9)
    assert w.ended == []
    w.wait(0.2)
    assert w.ended == [(0, Outcome.ABORTED)] and w.p.aborted == 1
    n = len(w.sent)
    w.wait(2.0)
    assert len(w.sent) == n  # an aborted episode is not published any more
    w.p.request_reset("test", 2)  # the next episode starts at once
    assert w.sent[-1] == (1, 0)


def test_abort_after_zero_never_aborts():
    w = World(reply_timeout=0.5, abort_after=0.0)
    w.p.request_reset("test", 1)
    w.wait(60.0, tick=0.1)
    assert w.ended == [] and w.p.republished >= 100


def test_a_failed_step_ends_the_episode_without_a_state():
    w = World()
    w.advance = lambda action: None
    w.p._advance = w.advance
    w.p.request_reset("test", 1)
    assert w.p.on_reply("bad")
    assert not w.p.running and w.sent == [(0, 0)]
    w.wait(2.0)
    assert w.sent == [(0, 0)]  # nothing re-published for a dead episode


@pytest.mark.parametrize("kwargs, field", [({"reply_timeout": 0.0}, "reply_timeout"),
                                           ({"reply_timeout": float("inf")}, "reply_timeout"),
                                           ({"abort_after": float("nan")}, "abort_after")])
def test_bad_settings_name_the_parameter(kwargs, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        World(**kwargs)


@pytest.mark.parametrize("stamped", [False, True])
def test_an_interrupted_episode_ends_aborted_and_the_stop_command_steps_nothing(stamped):
    # a deactivated policy's zero command was the reply to the state it never saw, and the episode went on
    w = World(length=10, reply_timeout=0.5, stamped=stamped)
    w.p.request_reset("test", 1)
    w.p.on_reply("a0", matches=True if stamped else None)
    assert w.p.interrupt("interrupted: /policy_node left the active state (deactivating)")
    assert w.ended == [(0, Outcome.ABORTED)] and w.p.aborted == 1
    assert not w.p.on_reply("stop", matches=True if stamped else None)  # even one with the current stamp
    assert [(s, a) for _, s, a in w.actions] == [(0, "a0")]
    assert not w.p.interrupt("again")  # nothing running: nothing to end
    w.p.request_reset("test", 2)
    assert w.p.on_reply("b0", matches=True if stamped else None)  # the next episode's first reply steps it
    assert [(e, s, a) for e, s, a in w.actions][-1] == (1, 0, "b0")


def test_a_plain_reply_received_before_its_state_went_out_steps_nothing():
    """A policy's watchdog stop that the simulator received while it was busy (a long reset or step) is taken
    from the queue only after the next state went out; by its receive time it answers no copy, so the real
    replies keep their states (without the receive time it would step the new state, and every later reply
    would lag one state behind)."""
    wall = {"ns": 1_000}
    w = World(length=3, wall_clock=lambda: wall["ns"])
    w.p.request_reset("test", 1)  # state (0, 0) goes out at wall 1000
    wall["ns"] = 1_600  # the step of a0 ends and state (0, 1) goes out at wall 1600
    assert w.p.on_reply("a0", received_ns=1_500) and w.sent[-1] == (0, 1)
    assert not w.p.on_reply("watchdog stop", received_ns=1_550)  # received during the step
    assert w.p.on_reply("a1", received_ns=1_700) and w.sent[-1] == (0, 2)
    assert w.p.on_reply("a2", received_ns=None)  # an unknown receive time is not compared
    assert [a for _, _, a in w.actions] == ["a0", "a1", "a2"] and w.ended == [(0, Outcome.SUCCESS)]
    assert w.p.early == 1 and w.p.figures()["early_replies"] == 1 and w.p.ignored == 1

    old = World(length=3)  # without a wall clock (the old behaviour): the stop steps state (0, 1)
    old.p.request_reset("test", 1)
    old.p.on_reply("a0")
    old.p.on_reply("watchdog stop")
    assert [a for _, _, a in old.actions] == ["a0", "watchdog stop"]
