"""One evaluation per lane at a time: two `snce-nav evaluate --backend zenoh` clients started together against
one batched serve, in both placements. Each either gets exactly the in-process per-episode results (exit 0)
or is refused in one line naming the lane's owner (exit 2); never a different result with exit 0. Once the
owner finishes, its tokens go and the lanes are free for the next client. Also: a client whose gid another
session forges gets its episodes changed and exits 2 with the reason. All on 127.0.0.1."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest

from snce_nav.eval.metrics import summarize
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.ros.cdr import encode_twist
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.zenoh import dialect as zd
from snce_nav.zenoh.remote import ZenohEvaluationError, evaluate_zenoh, far_side_figures
from snce_nav.zenoh.serve_process import ServeProcess
from snce_nav.zenoh.session import open_session, session_config
from snce_nav.zenoh.wire import LaneKeys, lane_namespace

CONFIG = SimConfig()
EPISODES = 16
CLI = [sys.executable, "-m", "snce_nav.cli.main", "evaluate", "--backend", "zenoh", "--no-progress"]


def reference(episodes: int = EPISODES) -> list:
    return json.loads(json.dumps(summarize(run_episodes(make_policy("orca"), CONFIG,
                                                        phase_seeds("test", episodes)))["per_episode"]))


def client(endpoint: str, out, remote: bool) -> subprocess.Popen:
    cmd = [*CLI, "--connect", endpoint, "--lanes", "2", "--episodes", str(EPISODES), "--json", str(out)]
    return subprocess.Popen(cmd + (["--remote-policy"] if remote else []), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("remote", [False, True], ids=["policy_on_serve", "remote_policy"])
def test_two_clients_at_once_each_equal_in_process_or_refused(tmp_path, remote):
    serve = ServeProcess.start(CONFIG, lanes=2, sim="batched", policy=None if remote else "orca")
    expected = reference()
    try:
        procs = [client(serve.endpoint, tmp_path / f"c{i}.json", remote) for i in range(2)]
        results = [(p.wait(timeout=120), *p.communicate()) for p in procs]
        succeeded = 0
        for i, (code, _, err) in enumerate(results):
            if code == 0:
                assert json.loads((tmp_path / f"c{i}.json").read_text())["per_episode"] == expected
                succeeded += 1
            else:
                assert code == 2, err[-3000:]
                lines = err.strip().splitlines()
                assert len(lines) == 1 and "lane in use" in lines[0] and "is owned by client" in lines[0], err
        assert succeeded >= 1
        # the owner's tokens are gone once it finished: a third client gets the lanes at once
        third = client(serve.endpoint, tmp_path / "c2.json", remote)
        code, _, err = third.wait(timeout=120), *third.communicate()
        assert code == 0, err[-3000:]
        assert json.loads((tmp_path / "c2.json").read_text())["per_episode"] == expected
        with open_session(session_config(mode="client", connect=[serve.endpoint]), 10.0) as session:
            figures = far_side_figures(session, 0, 5.0)["ownership"]
        refused = sum(lane["refused_resets"] for lane in figures["per_lane"])
        assert refused >= 1 if succeeded == 1 else True
        assert figures["owners"] == [None, None]  # nobody holds a lane now
    finally:
        serve.stop()


def test_a_forged_command_under_the_clients_gid_makes_the_run_fail():
    """Another session reads the client's cmd_vel gid from its liveliness token and puts Twists with it: the
    serve cannot tell them from the client's, steps the episode with them, and credits the client with more
    commands than it sent, which the client finds at the end: exit non-zero, the reason in one line."""
    seeds = phase_seeds("test", 4)
    serve = ServeProcess.start(CONFIG, lanes=1, sim="batched")
    stop = threading.Event()

    def forge() -> None:
        session = open_session(session_config(mode="client", connect=[serve.endpoint]), 10.0)
        try:
            key = LaneKeys.make("rmw_zenoh", lane_namespace(0, 1)).cmd_vel
            gid, seq = None, 10**6
            while not stop.is_set():
                if gid is None:
                    for reply in session.liveliness().get("@ros2_lv/0/**", timeout=1.0):
                        info = zd.parse_token(str(reply.ok.key_expr)) if reply.ok is not None else None
                        if info and info["node_name"] == "snce_nav_evaluator" and info.get("name") == "/cmd_vel":
                            gid = zd.entity_gid(str(reply.ok.key_expr))
                    continue
                seq += 1
                session.put(key, encode_twist(0.0, 0.0, 0.0), attachment=zd.Attachment(seq, 0, gid).encode())
                time.sleep(0.002)
        finally:
            session.close()

    forger = threading.Thread(target=forge, daemon=True)
    forger.start()
    try:
        with pytest.raises(ZenohEvaluationError) as err:
            evaluate_zenoh("orca", CONFIG, seeds, connect=serve.endpoint, remote_policy=True)
    finally:
        stop.set()
        forger.join(10)
        serve.stop()
    message = str(err.value)
    assert "may be contaminated" in message and "which sent" in message and "\n" not in message
    assert err.value.stats.contaminated


def test_ownership_rules_in_process():
    """The rules themselves: first reset owns, others refused naming the owner; commands only from the owner
    (a verified owner: from its own session; an owner with random gids: from senders no token names); the
    owner's session leaving, or its silence, frees the lane."""
    from snce_nav.zenoh.ownership import Graph, Ownership

    now = [0.0]
    graph = Graph()
    tokens = {}
    for zid in ("aaaa", "bbbb"):
        for kind, name in (("client", "crowd/reset"), ("publisher", "cmd_vel")):
            make = zd.client_token if kind == "client" else zd.publisher_token
            ros_type = "snce_nav_msgs/srv/ResetEpisode" if kind == "client" else "geometry_msgs/msg/Twist"
            key = make(domain_id=0, zid=zid, node_id=0, entity_id=len(tokens) + 1, node_name="snce_nav_evaluator",
                       name=name, ros_type=ros_type)
            graph.put(key)
            tokens[(zid, kind)] = key
    gid = {k: zd.entity_gid(v) for k, v in tokens.items()}
    owners = Ownership(2, graph, timeout=30.0, clock=lambda: now[0])
    assert owners.accepts(0, b"x" * 16)  # nobody owns the lanes: any command
    assert owners.claim(0, gid[("aaaa", "client")]) is None
    refusal = owners.claim(0, gid[("bbbb", "client")])
    assert refusal.startswith("lane in use") and "aaaa" in refusal
    assert owners.claim(1, gid[("bbbb", "client")]).startswith("lane in use")  # one evaluation per lane set
    assert owners.accepts(0, gid[("aaaa", "publisher")])  # the owner's own publisher (same session)
    assert not owners.accepts(0, gid[("bbbb", "publisher")]) and not owners.accepts(0, b"x" * 16)
    assert owners.figures()["per_lane"][0] == {"refused_resets": 1, "foreign_commands": 2, "owners": 1}
    assert owners.figures()["per_lane"][1]["refused_resets"] == 1
    assert owners.figures()["clients"]["aaaa"]["commands"] == [1, 0]
    assert graph.delete(tokens[("aaaa", "client")]) is None  # its publisher token is still there
    assert graph.delete(tokens[("aaaa", "publisher")]) == "aaaa"
    assert owners.release("bbbb") == [] and owners.release("aaaa") == [0, 1]
    assert owners.claim(1, b"r" * 16) is None  # random gids: identified by the gid itself
    assert owners.accepts(1, b"s" * 16) and not owners.accepts(1, gid[("bbbb", "publisher")])
    assert owners.claim(0, gid[("bbbb", "client")]) is not None
    now[0] = 31.0
    assert owners.expire() == [0, 1] and owners.figures()["owners"] == [None, None]
    assert owners.claim(0, gid[("bbbb", "client")]) is None
    now[0] = 62.0
    assert owners.expire() == [0, 1]


def test_a_reset_that_comes_before_its_token_still_owns_for_the_same_client():
    """A loaded machine: the client's first reset reaches the serve before its liveliness tokens, so the lane
    is owned by the bare gid; once the tokens arrive the same client's next reset and commands are its own,
    another client is still refused, and the session leaving frees the lanes."""
    from snce_nav.zenoh.ownership import Graph, Ownership

    graph = Graph()
    keys = {kind: (zd.client_token if kind == "client" else zd.publisher_token)(
        domain_id=0, zid="cccc", node_id=0, entity_id=i + 1, node_name="snce_nav_evaluator",
        name="crowd/reset" if kind == "client" else "cmd_vel",
        ros_type="snce_nav_msgs/srv/ResetEpisode" if kind == "client" else "geometry_msgs/msg/Twist")
        for i, kind in enumerate(("client", "publisher"))}
    other = zd.client_token(domain_id=0, zid="dddd", node_id=0, entity_id=9, node_name="snce_nav_evaluator",
                            name="crowd/reset", ros_type="snce_nav_msgs/srv/ResetEpisode")
    owners = Ownership(1, graph)
    reset_gid = zd.entity_gid(keys["client"])
    assert owners.claim(0, reset_gid) is None and owners.owner() == reset_gid.hex()  # no token yet
    for key in (*keys.values(), other):
        graph.put(key)
    assert owners.claim(0, reset_gid) is None and owners.owner() == "cccc"
    assert owners.accepts(0, zd.entity_gid(keys["publisher"]))
    assert owners.claim(0, zd.entity_gid(other)).startswith("lane in use")
    graph.delete(keys["client"])
    assert graph.delete(keys["publisher"]) == "cccc" and owners.release("cccc") == [0]
