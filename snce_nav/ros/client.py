"""``GraphClient``: an rclpy node of this process, in its own Context, that its owner spins until a condition holds.

The ROS evaluation backend (reset client and episode listener), ``snce-nav-graph``'s episode counter and the
tests' probe each talk to a graph of node processes through one. Its own Context (not rclpy's global one)
puts it on the given domain and lets it shut down without touching any other rclpy user of the process.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from snce_nav.ros.errors import GraphError
from snce_nav.ros.processes import NodeProcess
from snce_nav.ros.spin import FastSpinner


class GraphClient:
    """A node named ``name`` on ``domain_id`` (None: the environment's ROS_DOMAIN_ID) with its own executor.

    ``turn``: the longest one spin turn waits for work before the loops below check their condition again.
    ``close`` (or leaving a ``with`` block) destroys the node and shuts the context down.
    """

    def __init__(self, name: str, domain_id: int | None = None, *, turn: float = 0.05) -> None:
        self.turn = float(turn)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        try:
            self.node = rclpy.create_node(name, context=self.context)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            rclpy.shutdown(context=self.context)
            raise
        self.spinner: FastSpinner | None = None

    def fast_path(self, hot: Sequence) -> None:
        """From now on serve the ``hot`` subscriptions through ``FastSpinner`` (``snce_nav.ros.spin``)."""
        self.spinner = FastSpinner(self.node, self.executor, hot)

    def spin_once(self, timeout: float) -> None:
        """Wait up to ``timeout`` seconds and handle what became ready."""
        if self.spinner is not None:
            self.spinner.spin_once(timeout)
        else:
            self.executor.spin_once(timeout_sec=timeout)

    def spin_until(self, ready: Callable[[], bool], timeout: float, what: str = "a condition",
                   processes: Sequence[NodeProcess] = ()) -> None:
        """Spin until ``ready()``; GraphError after ``timeout`` seconds, or as soon as one of ``processes`` exits."""
        deadline = time.monotonic() + timeout
        while not ready():
            if time.monotonic() > deadline:
                raise GraphError(f"timed out after {timeout:g}s waiting for {what}")
            for p in processes:
                if not p.alive():
                    raise GraphError(f"{p.name} exited with code {p.proc.returncode} while waiting for {what}:\n"
                                     + p.log_text()[-3000:])
            self.spin_once(self.turn)

    def spin_for(self, seconds: float) -> None:
        """Spin (handling whatever arrives) for ``seconds``."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.spin_once(min(self.turn, left))

    def call(self, client: Any, request: Any, timeout: float, what: str) -> Any:
        """Call a service through ``client`` (made on this node) and spin until its response, which it returns."""
        future = client.call_async(request)
        self.spin_until(future.done, timeout, what)
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        if self.context.ok():
            rclpy.shutdown(context=self.context)

    def __enter__(self) -> "GraphClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
