"""The lockstep protocol through real DDS: start-up in any order with the recorder on, a policy_node SIGKILLed
and restarted mid-run, `evaluate --backend ros` surviving a policy restart.

``start_in_order`` is also the 50-start benchmark: ``.venv/bin/python tests/test_ros_lockstep.py 50``;
``restart_policy`` is the restart benchmark, which prints how long each resumption took:
``.venv/bin/python tests/test_ros_lockstep.py restarts 12``.
"""
from __future__ import annotations

import os
import random
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from snce_nav_msgs.msg import CrowdState, EpisodeStatus  # noqa: E402

from snce_nav.eval.rollout import run_episodes  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.ros import cdr, names, qos  # noqa: E402
from snce_nav.ros.params import SIM_NODE_DEFAULTS  # noqa: E402
from snce_nav.ros.backend import evaluate_ros  # noqa: E402
from snce_nav.sim.config import SimConfig, phase_seeds  # noqa: E402
from snce_nav.sim.episode import Outcome  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_support import ros_graph  # noqa: E402

YAML = Path(__file__).resolve().parents[1] / "config" / "snce_nav.yaml"
NODES = {"sim_node": {"min_subscribers": 1, "auto_reset": True, "episodes": 2},
         "policy_node": {"policy": "orca"},
         "recorder_node": {"policy": "orca"}}


def _listen(probe) -> dict:
    got = {"states": [], "final": []}
    probe.node.create_subscription(
        CrowdState, names.CROWD_STATE,
        lambda d: got["states"].append((time.monotonic(), *(lambda s: (s.episode_id, s.step))(cdr.decode_crowd_state(d)))),
        qos.reliable(1000), raw=True)
    probe.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS,
                                   lambda m: m.outcome != m.RUNNING and got["final"].append(m), qos.status_history())
    return got


def start_in_order(workdir: Path, order: list[str], delay: float, timeout: float = 60.0) -> str | None:
    """Start the three nodes with the shipped YAML in ``order``, ``delay`` s apart; None if 2 episodes end
    within ``timeout`` s after the last start, else what went wrong."""
    with ros_graph(workdir) as (graph, probe):
        got = _listen(probe)
        for i, name in enumerate(order):
            if i:
                probe.spin_for(delay)
            graph.start(name, {**NODES[name], **({"bag": str(workdir / "bag")} if name == "recorder_node" else {})},
                        params_files=[YAML])
        end = time.monotonic() + timeout
        while len(got["final"]) < 2:
            if time.monotonic() > end:
                return f"{order} delay {delay:g}s: {len(got['final'])} episodes ended, {len(got['states'])} states"
            dead = graph.exited()
            if dead:
                return f"{order}: {dead[0].name} exited: {dead[0].log_text()[-1500:]}"
            probe.spin_once(0.05)
        if any(m.outcome == EpisodeStatus.ABORTED for m in got["final"]):
            return f"{order}: an episode was aborted"
    return None


def test_start_up_in_any_order_with_the_recorder_on_never_stalls(tmp_path):
    # the trap first (policy 3 s after sim_node and recorder, the shipped YAML), then random orders
    rng = random.Random(int(os.environ.get("SNCE_STARTS_SEED", "0")))
    runs = [(["sim_node", "recorder_node", "policy_node"], 3.0)]
    for _ in range(int(os.environ.get("SNCE_STARTS", "1"))):
        order = list(NODES)
        rng.shuffle(order)
        runs.append((order, rng.uniform(0.0, 2.0)))
    for k, (order, delay) in enumerate(runs):
        problem = start_in_order(tmp_path / f"run{k}", order, delay)
        assert problem is None, problem


def _policy_gids(probe) -> set:
    return {bytes(i.endpoint_gid) for i in probe.node.get_publishers_info_by_topic(
        probe.node.resolve_topic_name(names.CMD_VEL))}


# Reliable DDS delivers each writer's samples in order, so one lost sample holds back the ones after it until
# the writer repairs it; on the 2 loaded cores the probe sometimes gets no state for 2-3 s after a kill (the
# restart benchmark prints it). The restart test therefore waits for events instead of watching a fixed
# window, and gives sim_node three times the shipped abort_after (a restart also costs a process start):
# it checks that the episode resumes, the restart benchmark measures how fast.
ABORT_AFTER = 3 * SIM_NODE_DEFAULTS["abort_after"]


def _published_again(states: list) -> bool:
    """The last two states received are the same (episode, step): a copy went out again without a step."""
    return len(states) >= 2 and states[-1][1:] == states[-2][1:]


def restart_policy(workdir: Path) -> tuple[float, float]:
    """SIGKILL the policy mid-run, restart it; check that the run resumes with nothing stepped twice and no
    episode aborted. Returns the seconds from the kill to the state seen twice since (one or two
    ``reply_timeout``s when nothing is held back), and from the restarted policy's cmd_vel publisher
    appearing to the first new state (one or two ``reply_timeout``s plus discovery)."""
    with ros_graph(workdir) as (graph, probe):
        got = _listen(probe)
        graph.start("sim_node", {"min_subscribers": 1, "publish_odom": False, "abort_after": ABORT_AFTER},
                    params_files=[YAML])
        first = graph.start("policy_node", {"policy": "orca"}, params_files=[YAML])
        # killed mid-episode (a robot needs at least 32 steps to cross), so no new episode starts meanwhile
        probe.spin_until(lambda: got["states"] and got["states"][-1][2] >= 10, 60, "step 10 of an episode")
        first.send(signal.SIGKILL)
        killed = time.monotonic()
        first.stop()
        # nothing moves without a policy: after the replies already sent, the same state goes out again
        killed_at = len(got["states"])
        probe.spin_until(lambda: _published_again(got["states"][killed_at:]), ABORT_AFTER / 3,
                         "the unanswered state published again")
        last = max((e, s) for _, e, s in got["states"])
        assert got["states"][-1][1:] == last, (got["states"][-1], last)
        again = got["states"][-1][0] - killed
        before = _policy_gids(probe)
        graph.start("policy_node", {"policy": "orca"}, "policy_node_2", params_files=[YAML])
        probe.spin_until(lambda: _policy_gids(probe) - before, 60, "the restarted policy's cmd_vel publisher")
        ready = time.monotonic()
        probe.spin_until(lambda: max((e, s) for _, e, s in got["states"]) > last, ABORT_AFTER, "progress")
        resumed = next(t for t, e, s in got["states"] if (e, s) > last) - ready
        n_final = len(got["final"])
        probe.spin_until(lambda: len(got["final"]) > n_final + 1, 60, "two more episodes")
        assert not any(m.outcome == EpisodeStatus.ABORTED for m in got["final"])
        # no state was stepped twice: each episode's distinct steps are 0..T without gaps
        for ep in {e for _, e, _ in got["states"]}:
            steps = sorted({s for _, e, s in got["states"] if e == ep})
            assert steps == list(range(steps[0], steps[-1] + 1)), ep
    return again, resumed


def test_a_policy_killed_mid_run_and_restarted_resumes_the_episode(tmp_path):
    # how fast is for the benchmark (`... test_ros_lockstep.py restarts 12`); restart_policy checks the rest
    restart_policy(tmp_path)


def _child_pid(module: str) -> int:
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat[1]) == os.getpid() and module.encode() in cmd:
            return int(entry.name)
    raise LookupError(f"no child process running {module}")


def test_evaluate_survives_a_policy_restart_and_reports_it():
    config = SimConfig()
    seeds = phase_seeds("test", 5, 1000)
    killed = []

    def on_episode(index, record):
        if index == 1:
            pid = _child_pid("policy_node")
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    records, stats = evaluate_ros("orca", config, seeds, on_episode=on_episode)
    reference = run_episodes(make_policy("orca"), config, seeds)
    assert killed and [r.seed for r in records] == seeds
    for got, ref in zip(records, reference):
        assert (got.outcome, got.time, got.ret) == (ref.outcome, ref.time, ref.ret), got.seed
        np.testing.assert_array_equal(got.robot_path, ref.robot_path)
    assert stats.policy_restarts == 1 and stats.restart_seeds == [seeds[2]] and stats.aborted_seeds == []
    assert stats.to_dict()["policy_restarts"] == 1


def test_a_policy_that_never_answers_gets_the_episode_aborted_and_reported(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        got = _listen(probe)
        graph.start("sim_node", {"min_subscribers": 1, "wait_for_policy": False, "abort_after": 1.5,
                                 "reply_timeout": 0.3, "episodes": 2})
        probe.spin_until(lambda: len(got["final"]) >= 2, 30, "two aborted episodes")
        assert [m.outcome for m in got["final"][:2]] == [EpisodeStatus.ABORTED] * 2
        assert [m.seed for m in got["final"][:2]] == [1000, 1001] and got["final"][0].steps == 0
        assert len(got["states"]) >= 4  # state 0 was published again while it waited
        assert Outcome.ABORTED.final


if __name__ == "__main__":  # benchmarks: N starts in random order, or `restarts N` policy restarts
    import tempfile

    if len(sys.argv) > 1 and sys.argv[1] == "restarts":
        n = int(sys.argv[2]) if len(sys.argv) > 2 else 10
        with tempfile.TemporaryDirectory() as tmp:
            agains, waits = [], []
            for k in range(n):
                again, wait = restart_policy(Path(tmp) / f"restart{k}")
                agains.append(again)
                waits.append(wait)
                print(f"restart {k}: state seen again {again:.2f} s after the kill, resumed {wait:.2f} s after "
                      "the new cmd_vel publisher", flush=True)
        for what, xs in (("state seen again after the kill", agains), ("resumed after the new publisher", waits)):
            q = np.percentile(xs, [0, 50, 100])
            print(f"{n} restarts, {what}: min {q[0]:.2f} / median {q[1]:.2f} / max {q[2]:.2f} s")
        sys.exit(0)
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    rng = random.Random(1)
    stalls, t0 = [], time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(n):
            order = list(NODES)
            rng.shuffle(order)
            problem = start_in_order(Path(tmp) / f"run{k}", order, rng.uniform(0.0, 3.0))
            print(f"start {k}: {order} {'ok' if problem is None else problem}", flush=True)
            if problem is not None:
                stalls.append(problem)
    print(f"{n - len(stalls)}/{n} starts ran 2 episodes, {len(stalls)} stalls, {time.monotonic() - t0:.0f} s")
    sys.exit(1 if stalls else 0)
