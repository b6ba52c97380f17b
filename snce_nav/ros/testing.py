"""Support for multi-process ROS tests (tests/test_ros_*.py): a private domain, node processes that always
end, and an in-process probe node in its own rclpy context.

Every graph a test starts lives on a random ROS_DOMAIN_ID with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so
DDS traffic stays on loopback and parallel test runs do not see each other.
"""
from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from snce_nav.ros.params import write_params_file
from snce_nav.ros.processes import NodeProcess, graph_environment, node_command, random_domain_id, stop_all


class Graph:
    """Node processes on one private domain; ``close`` ends them all (SIGINT, then SIGKILL)."""

    def __init__(self, workdir: Path, domain_id: int | None = None) -> None:
        self.workdir = Path(workdir)
        self.domain_id = random_domain_id() if domain_id is None else domain_id
        self.env = graph_environment(self.domain_id)
        self.processes: dict[str, NodeProcess] = {}

    def start(self, executable: str, params: Mapping[str, Any] | None = None, name: str | None = None,
              remaps: tuple[str, ...] = ()) -> NodeProcess:
        name = name or executable
        params_file = write_params_file(self.workdir / f"{name}.yaml", {f"/**/{executable}": dict(params or {})})
        proc = NodeProcess(name, node_command(executable, params_file, remaps=remaps), self.env,
                           self.workdir / f"{name}.log")
        self.processes[name] = proc
        return proc

    def close(self) -> None:
        stop_all(list(self.processes.values()), grace=10.0)


class Probe:
    """An rclpy node in its own context on the graph's domain, with a spin-until helper."""

    def __init__(self, domain_id: int, name: str = "probe") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, ready: Callable[[], bool], timeout: float, what: str = "a condition") -> None:
        deadline = time.monotonic() + timeout
        while not ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:g}s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        if self.context.ok():
            rclpy.shutdown(context=self.context)


@contextmanager
def ros_graph(workdir: Path) -> Iterator[tuple[Graph, Probe]]:
    """A Graph and a Probe on the same fresh domain; both are closed whatever happens."""
    graph = Graph(workdir)
    probe = None
    try:
        probe = Probe(graph.domain_id)
        yield graph, probe
    finally:
        graph.close()
        if probe is not None:
            probe.close()
