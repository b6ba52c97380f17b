"""A node stops within a second of SIGINT/SIGTERM even while its main thread is busy in a long computation."""
from __future__ import annotations

import signal
import time

import pytest

pytest.importorskip("snce_nav_msgs")
from ros_support import ros_graph  # noqa: E402

# 1000 humans that do not fit a 24 m square: about 100 s of placement draws before the case is refused
CROWDED = {"human_num": 1000, "scenario": "square_crossing", "square_width": 24.0}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_interrupts_a_node_busy_placing_a_crowd(tmp_path, sig):
    with ros_graph(tmp_path) as (graph, probe):
        sim = graph.start("sim_node", CROWDED)
        # the node is in the graph before it places the crowd (its first reset, in the constructor)
        probe.spin_until(lambda: "sim_node" in probe.node.get_node_names(), 60, "sim_node in the graph", [sim])
        probe.spin_for(1.0)
        assert sim.alive(), sim.log_text()
        start = time.monotonic()
        sim.send(sig)
        code = sim.proc.wait(timeout=30)  # the old node went on placing for about 100 s
        took = time.monotonic() - start
    assert code == 128 + sig, sim.log_text()
    assert took < 2.0, took  # 0.5 s until the interruption, then rclpy's shutdown (generous under load)
    line = [ln for ln in sim.log_text().splitlines() if ln.strip()][-1]
    assert f"[WARN] [sim_node]: {signal.Signals(sig).name} came while the node was busy (starting)" in line
    assert "Traceback" not in sim.log_text()
