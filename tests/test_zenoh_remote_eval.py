"""Remote evaluation over Zenoh against a real `snce-nav serve` process, on loopback only.

Per-seed equality with the in-process backend in both placements (the policy next to the simulator, or
here), one lane and several; malformed payloads on the lanes' keys counted while the run finishes; a far
side that goes silent ends the run with the seeds not evaluated; a serve killed and started again mid-run
still lets the run finish, the seeds it cut short run again and reported. Every serve listens on a free
127.0.0.1 port and is stopped (it also dies with the test process).
"""
from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.ros.cdr import CDR_LE
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.zenoh.wire import LaneKeys, lane_namespace
from snce_nav.zenoh.remote import ZenohEvaluationError, evaluate_zenoh
from snce_nav.zenoh.serve_process import ServeProcess
from snce_nav.zenoh.session import open_session, session_config

CONFIG = SimConfig()


def assert_equal_to_inprocess(records, policy: str, seeds, exact: bool = True) -> None:
    """Bit for bit; ``exact`` False (a torch policy): torch's float32 results depend on the batch's size even
    in process (batch 10 vs 1 moves bc-snce's paths by up to 2e-6 m), so outcomes and step counts are equal
    and the paths and returns agree to that rounding."""
    reference = run_episodes(make_policy(policy), CONFIG, seeds)
    assert [r.seed for r in records] == list(seeds)
    for got, ref in zip(records, reference):
        assert (got.outcome, got.steps) == (ref.outcome, ref.steps), got.seed
        if exact:
            assert (got.time, got.ret) == (ref.time, ref.ret), got.seed
            np.testing.assert_array_equal(got.robot_path, ref.robot_path)
            np.testing.assert_array_equal(got.actions, ref.actions)
        else:
            assert got.time == ref.time and abs(got.ret - ref.ret) < 1e-6, got.seed
            np.testing.assert_allclose(got.robot_path, ref.robot_path, rtol=0, atol=1e-5)


@pytest.mark.parametrize("policy, episodes, lanes, remote", [
    ("orca", 20, 1, False), ("orca", 20, 1, True), ("orca", 24, 4, False), ("orca", 24, 2, True),
    ("bc-snce", 10, 2, True)])
def test_remote_evaluation_equals_in_process(policy, episodes, lanes, remote):
    seeds = phase_seeds("test", episodes)
    records, stats = evaluate_zenoh(policy, CONFIG, seeds, lanes=lanes, remote_policy=remote, sim="batched")
    assert_equal_to_inprocess(records, policy, seeds, exact=policy == "orca")
    figures = stats.to_dict()
    assert figures["placement"] == ("b" if remote else "a") and figures["lanes"] == lanes
    assert figures["env_steps"] == sum(r.steps for r in records) == figures["far_side"]["steps"]
    assert figures["dropped"]["total"] == 0 and figures["affected_seeds"] == []
    assert len(figures["far_side"]["per_lane"]) == lanes


def _client(endpoint: str) -> zenoh.Session:
    return open_session(session_config(mode="client", connect=[endpoint]), timeout_s=10.0)


GARBAGE = [b"", b"\x00", CDR_LE, CDR_LE + b"\x01\x02\x03", b"\xff" * 64, CDR_LE + b"\xff" * 300]


def test_malformed_payloads_on_the_lane_keys_are_counted_and_the_run_finishes():
    seeds = phase_seeds("test", 12)
    serve = ServeProcess.start(CONFIG, lanes=2, sim="batched")
    spammer = None
    stop = threading.Event()
    try:
        def spam() -> None:
            session = _client(serve.endpoint)
            try:
                keys = [LaneKeys.make("rmw_zenoh", lane_namespace(k, 2)) for k in range(2)]
                while not stop.is_set():
                    for lane in keys:
                        for junk in GARBAGE:
                            session.put(lane.cmd_vel, junk)
                            session.put(lane.state, junk)
                            session.put(lane.status, junk)
                        list(session.get(lane.reset, payload=b"\x00\x01", timeout=1.0))
                    time.sleep(0.01)
            finally:
                session.close()

        spammer = threading.Thread(target=spam, daemon=True)
        spammer.start()
        records, stats = evaluate_zenoh("orca", CONFIG, seeds, connect=serve.endpoint, lanes=2, remote_policy=True)
    finally:
        stop.set()
        if spammer is not None:
            spammer.join(10)
        serve.stop()
    assert_equal_to_inprocess(records, "orca", seeds)
    figures = stats.to_dict()
    assert figures["dropped"]["total"] > 0  # the client dropped the junk on crowd/state and episode/status
    assert any("crowd/state" in key for key in figures["dropped"]["per_key"])
    assert any("episode/status" in key for key in figures["dropped"]["per_key"])
    far = figures["far_side"]["dropped"]
    assert any("cmd_vel" in key for key in far["per_key"]) and any("crowd/reset" in key for key in far["per_key"])
    assert "figures:" in serve.log_text()  # the serve ended cleanly on SIGTERM, with its figures


def test_a_silent_far_side_ends_the_run_naming_the_seeds_not_evaluated():
    seeds = phase_seeds("test", 8)
    serve = ServeProcess.start(CONFIG, lanes=1, sim="batched", policy="orca")
    stopped = []

    def on_episode(index, record):
        if index == 1:
            os.kill(serve.process.pid, signal.SIGSTOP)
            stopped.append(index)

    try:
        with pytest.raises(ZenohEvaluationError) as err:
            evaluate_zenoh("orca", CONFIG, seeds, connect=serve.endpoint, stall_timeout=1.0, give_up_after=2.0,
                           query_timeout=0.5, on_episode=on_episode)
    finally:
        os.kill(serve.process.pid, signal.SIGCONT)
        serve.stop()
    assert stopped
    assert err.value.unevaluated == seeds[2:]
    assert [r.seed for r in err.value.records] == seeds[:2]
    message = str(err.value)
    assert serve.endpoint in message and "\n" not in message
    assert f"6 seeds not evaluated: {seeds[2]}-{seeds[-1]}" in message  # as a run of seeds


def _kill_serve_mid_run(seeds) -> tuple[list, set]:
    """Evaluate ``seeds`` on 4 lanes, SIGKILL the serve after the 6th episode and start another on its endpoint;
    check the run finished exactly, and return the seeds run again and those finished before the kill."""
    serve = ServeProcess.start(CONFIG, lanes=4, sim="batched", policy="orca")
    endpoint = serve.endpoint
    servers = [serve]
    finished = threading.Event()

    def restart() -> None:
        servers[0].stop()  # SIGKILLed already
        time.sleep(0.5)
        servers.append(ServeProcess.start(CONFIG, lanes=4, sim="batched", policy="orca", listen=endpoint))
        finished.wait(60)  # a child dies with the thread that started it (PR_SET_PDEATHSIG)

    restarter = threading.Thread(target=restart, daemon=True)

    before = set()  # the seeds finished before the kill

    def on_episode(index, record):
        if index <= 5:
            before.add(record.seed)
        if index == 5:  # the other lanes are mid-episode (or between two)
            servers[0].process.send(signal.SIGKILL)
            restarter.start()

    try:
        records, stats = evaluate_zenoh("orca", CONFIG, seeds, connect=endpoint, lanes=4, stall_timeout=2.0,
                                        give_up_after=30.0, on_episode=on_episode)
    finally:
        for s in servers:
            s.stop()
        finished.set()
    assert len(servers) == 2
    assert_equal_to_inprocess(records, "orca", seeds)
    return stats.to_dict()["affected_seeds"], before


def test_a_serve_killed_and_started_again_mid_run_lets_the_run_finish_and_reports_the_seeds():
    seeds = phase_seeds("test", 16)
    # a loaded client may take the other lanes' episode ends with the 6th, so that the kill falls between
    # episodes everywhere and nothing is run again: then the kill is tried again, up to 3 times
    for _ in range(3):
        affected, before = _kill_serve_mid_run(seeds)
        assert len(affected) <= 3 and not set(affected) & before  # one kill: at most one per other lane
        if affected:
            break
    assert affected, "3 kills, none of them mid-episode on any lane"


def test_the_seeds_an_error_names_fit_one_short_line():
    from snce_nav.zenoh.remote import seed_ranges

    assert seed_ranges([1003, 1001, 1002, 1007]) == "1001-1003, 1007"
    text = seed_ranges(list(range(1000, 1500, 2)))
    assert len(text) < 120 and text.endswith("and 242 more runs")
