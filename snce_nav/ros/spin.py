"""Spinning the nodes: ``run_node`` (behind every node's ``main``, made by ``node_main``) and ``FastSpinner``,
a fast path for hot topics.

rclpy's executors rebuild a wait set and wrap every callback in a task on each turn, which costs about
0.2 ms per message here, twice per lockstep step. ``FastSpinner`` keeps one wait set, takes messages of
the node's *hot* subscriptions itself and calls their callbacks directly (the pattern of
``rclpy.wait_for_message``); whenever anything else is ready (a service request, a timer, a client
response, another subscription), and at least every ``slow_period`` seconds, it hands one turn to the
ordinary executor, which serves everything as usual. Callbacks are the ones the subscriptions were created
with, so a node behaves the same under either spinner.
"""
from __future__ import annotations

import re
import signal
import sys
import threading
import time
from typing import Callable, Sequence

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from snce_nav.errors import SnceNavError
from snce_nav.ros import params


# Seconds a stop signal waits for the main thread to come back to the spin loop before it is interrupted.
INTERRUPT_AFTER = 0.5


class NodeInterrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM came while the main thread was busy and it did not return in INTERRUPT_AFTER seconds."""


class FastSpinner:
    """Spin ``node`` (already added to ``executor``) with a fast path for ``hot`` subscriptions (those ready
    at once are served in the order of the list)."""

    def __init__(self, node: Node, executor: Executor, hot: Sequence, slow_period: float = 0.05) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.signals import SignalHandlerGuardCondition

        self._rclpy = rclpy_implementation
        self.node = node
        self.executor = executor
        self._use_hot(hot)
        self.slow_period = float(slow_period)
        self._sigint = SignalHandlerGuardCondition(context=node.context)
        self._sizes: tuple | None = None
        self._wait_set = None
        self._last_slow = 0.0

    def _use_hot(self, hot: Sequence) -> None:
        self._hot_source = hot
        self.hot = {sub.handle.pointer: sub for sub in hot}
        self._rank = {pointer: k for k, pointer in enumerate(self.hot)}  # ready ones are served in this order

    def _build(self):
        n = self.node
        hot = getattr(n, "hot_subscriptions", self._hot_source)
        if hot is not self._hot_source:  # a lifecycle node makes and destroys its subscriptions
            self._use_hot(hot)
        subs, timers = list(n.subscriptions), list(n.timers)
        clients = list(n.clients)
        # Services wake the fast loop only when the node names them (``hot_services``, e.g. sim_node's reset);
        # the others (parameters, lifecycle) are served by the executor's turn, at least every slow_period:
        # every entity in the wait set costs each wait, and the turn is on every lockstep step.
        hot_services = getattr(n, "hot_services", None)
        services = list(n.services) if hot_services is None else list(hot_services)
        sizes = (len(subs), 1, len(timers), len(clients), len(services), 0)
        if sizes != self._sizes:
            self._wait_set = self._rclpy.WaitSet(*sizes, n.context.handle)
            self._sizes = sizes
        ws = self._wait_set
        ws.clear_entities()
        for s in subs:
            ws.add_subscription(s.handle)
        for c in clients:
            ws.add_client(c.handle)
        for s in services:
            ws.add_service(s.handle)
        for t in timers:
            ws.add_timer(t.handle)
        ws.add_guard_condition(self._sigint.handle)
        return ws

    def spin_once(self, timeout_sec: float) -> None:
        """Wait up to ``timeout_sec`` and handle what became ready (raises ExternalShutdownException on shutdown)."""
        if not self.node.context.ok():
            raise ExternalShutdownException()
        now = time.monotonic()
        budget = max(0.0, min(timeout_sec, self._last_slow + self.slow_period - now))
        ws = self._build()
        ws.wait(int(budget * 1e9))
        if self._sigint.handle.pointer in ws.get_ready_entities("guard_condition") or not self.node.context.ok():
            raise ExternalShutdownException()
        other = bool(ws.get_ready_entities("timer") or ws.get_ready_entities("client")
                     or ws.get_ready_entities("service"))
        ready = ws.get_ready_entities("subscription")
        if len(ready) > 1:  # in the order of the node's hot list (sim_node: lifecycle events before cmd_vel)
            ready = sorted(ready, key=lambda pointer: self._rank.get(pointer, len(self._rank)))
        for pointer in ready:
            sub = self.hot.get(pointer)
            if sub is None:
                other = True
                continue
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is not None:
                # a callback of two arguments gets (message, MessageInfo), as the executor gives it
                with_info = sub._callback_type is sub.CallbackType.WithMessageInfo
                sub.callback(*taken) if with_info else sub.callback(taken[0])
        if other or time.monotonic() - self._last_slow >= self.slow_period:
            self._last_slow = time.monotonic()
            self.executor.spin_once(timeout_sec=0)


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> None:
    """Spin the node made by ``factory`` until SIGINT/SIGTERM, then close it cleanly.

    A node may list ``hot_subscriptions`` (served by FastSpinner; it may replace the list later) and define
    ``close()``, which runs after spinning ends, however it ended, before the node is destroyed and rclpy
    shuts down.

    A user's mistake while the node is made (a parameter of the wrong type, out of range or unknown to the
    node, a checkpoint that does not load: any ``SnceNavError``) is logged as one line and the process
    exits with code 2, without a traceback (the nodes call ``params.check_unknown`` right after declaring
    their parameters, before they load a policy or create a bag). The node's parameters follow ``snce_nav.ros.params``'s
    precedence rules, resolved from the same arguments rclpy gets.

    SIGINT and SIGTERM only set a flag, which the spin loop reads between turns (at least every 0.1 s);
    the node is then closed, destroyed and rclpy shut down, in that order, by this thread alone. When the
    main thread is busy elsewhere (making the node, e.g. placing a crowd, or inside a long callback such as
    a reset) and has not come back to the loop INTERRUPT_AFTER seconds after the signal, ``NodeInterrupted``
    is raised where it is (a SIGALRM timer; Python code sees it between two bytecodes, one long call into
    compiled code when that call returns): the node is closed and destroyed as above, one line says so and the
    process exits with 128 + the signal's number (130, 143), not 0, as its work was cut short. rclpy's
    own signal handling is off (``SignalHandlerOptions.NO``): on a signal it shuts the context down
    behind this thread's back, which may be creating or destroying entities at that moment, and Python's default
    handler raises KeyboardInterrupt wherever the main thread happens to be. Together they made about one
    stop in four crash (a segfault in destroy_publisher, close() output lost) or fail (RCLError: context
    not valid). A second signal while closing is ignored; SIGKILL still ends the process.
    """
    stop = threading.Event()
    closing = threading.Event()  # the loop has seen the signal (or ended): never interrupted from then on
    received: list[int] = []
    interrupted = False

    def on_signal(signum: int, _frame) -> None:
        if stop.is_set():
            return  # a second signal while closing: ignored
        received.append(signum)
        stop.set()
        signal.setitimer(signal.ITIMER_REAL, INTERRUPT_AFTER)

    def on_alarm(_signum: int, _frame) -> None:
        if received and not closing.is_set():
            raise NodeInterrupted(received[0])

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, on_signal)
        previous[signal.SIGALRM] = signal.signal(signal.SIGALRM, on_alarm)
    argv = sys.argv if args is None else list(args)
    failed: str | None = None
    node = None
    try:
        params.use_arguments(argv)
        try:
            rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        except Exception as err:  # rcl refuses the arguments (e.g. a parameters file it cannot parse)
            failed = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            return
        try:
            node = factory()  # each node checks its parameters' names itself (params.check_unknown), early
        except SnceNavError as err:
            failed = str(err)
            return
        except MemoryError as err:  # a size no range check caught: one line, not numpy's traceback
            failed = f"out of memory while starting the node ({err or 'MemoryError'}); use smaller parameters"
            return
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        hot = getattr(node, "hot_subscriptions", None)
        spinner = FastSpinner(node, executor, hot) if hot is not None else None
        while not stop.is_set():
            if spinner is not None:
                spinner.spin_once(0.1)
            else:
                executor.spin_once(timeout_sec=0.1)
    except NodeInterrupted:
        interrupted = True
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        closing.set()
        if previous:
            signal.setitimer(signal.ITIMER_REAL, 0)
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        name = getattr(factory, "node_name", None) or \
            re.sub(r"(?<!^)(?=[A-Z])", "_", getattr(factory, "__name__", "node")).lower()  # SimNode: sim_node
        if failed is not None:
            print(f"[FATAL] [{name}]: {failed}", file=sys.stderr, flush=True)
            raise SystemExit(2)
        if interrupted:
            signame, doing = signal.Signals(received[0]).name, "starting" if node is None else "in a callback"
            print(f"[WARN] [{name}]: {signame} came while the node was busy ({doing}) and it had not returned "
                  f"after {INTERRUPT_AFTER:g}s: interrupted there", file=sys.stderr, flush=True)
            raise SystemExit(128 + received[0])


def node_main(factory: Callable[[], Node]) -> Callable[[list[str] | None], None]:
    """The ``main(args=None)`` of a node executable: ``run_node(factory, args)``."""
    def main(args: list[str] | None = None) -> None:
        run_node(factory, args)

    main.__doc__ = f"Run {getattr(factory, '__name__', 'the node')} until SIGINT/SIGTERM (``run_node``)."
    return main
