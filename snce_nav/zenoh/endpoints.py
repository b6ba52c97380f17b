"""One thread's endpoints on a Zenoh session, without rclpy: publishers with rmw_zenoh's attachment, the inbox
the thread polls, and the count of payloads that did not decode. Both ends (``snce_nav.zenoh.lanes``, the
server, and ``snce_nav.zenoh.remote``, the evaluator) use them with the keys of ``snce_nav.zenoh.wire``.
"""
from __future__ import annotations

import math
import os
import queue
import time
from dataclasses import dataclass, field

import zenoh

from snce_nav.zenoh.dialect import GID_SIZE, Attachment


class Publisher:
    """A Zenoh publisher that puts every sample with rmw_zenoh's attachment (sequence number, wall-clock
    source timestamp, this publisher's gid). Reliable and blocking on congestion: lockstep loses nothing."""

    def __init__(self, session: zenoh.Session, key: str, gid: bytes | None = None) -> None:
        self.key = key
        self.gid = bytes(gid) if gid is not None else os.urandom(GID_SIZE)  # rmw_zenoh's: its token's hash
        self.sequence = 0
        self.publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                   reliability=zenoh.Reliability.RELIABLE)

    def put(self, payload: bytes) -> None:
        self.sequence += 1
        self.publisher.put(payload, attachment=Attachment(self.sequence, time.time_ns(), self.gid).encode())

    def matching(self) -> bool:
        """Whether a subscriber listens on the key."""
        return bool(self.publisher.matching_status.matching)

    def undeclare(self) -> None:
        self.publisher.undeclare()


class Inbox:
    """What one thread receives: samples from FIFO subscribers it polls, and events that callbacks queue.

    A sample waits in Zenoh's own channel, filled by Zenoh's network thread without Python or the GIL, until
    the loop takes it. A Python callback per sample (Zenoh's default) runs on a thread of its own that needs
    the GIL, and holds up the loop thread meanwhile: a put took until the far side's answer came
    (``benchmarks/zenoh_lanes.py --profile``). A full channel holds Zenoh's network thread up, so lockstep
    loses nothing. Rare events (query replies, liveliness, reset queries) still come through callbacks into
    ``events``. ``wait`` spins (yielding the CPU) until ``spin`` seconds after the last thing came, since in
    lockstep the next one usually comes within a fraction of a millisecond, then naps, from ``nap`` seconds
    growing to ``max_nap`` (an idle loop wakes some 500 times a second and spins not at all).
    """

    def __init__(self, capacity: int = 4096, spin: float = 0.002, nap: float = 0.0002,
                 max_nap: float = 0.002) -> None:
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.capacity, self.spin, self.nap, self.max_nap = capacity, spin, nap, max_nap
        self._subscribers: list[tuple[str, int, zenoh.Subscriber]] = []
        self._last_got, self._nap = -math.inf, nap  # when something last came; the next nap

    def subscribe(self, session: zenoh.Session, key: str, kind: str, lane: int) -> zenoh.Subscriber:
        """Samples on ``key`` arrive from ``take`` as ``(kind, lane, (payload bytes, attachment bytes or
        None))``."""
        subscriber = session.declare_subscriber(key, zenoh.handlers.FifoChannel(self.capacity))
        self._subscribers.append((kind, lane, subscriber))
        return subscriber

    def take(self) -> list[tuple]:
        """Everything that came, without waiting: the samples first, then the queued events (an event's
        samples that came before it are in their channels by the time it is queued)."""
        events = []
        while True:
            try:
                events.append(self.events.get_nowait())
            except queue.Empty:
                break
        samples = []
        for kind, lane, subscriber in self._subscribers:
            sample = subscriber.try_recv()
            while sample is not None:
                attachment = sample.attachment
                samples.append((kind, lane, (sample.payload.to_bytes(),
                                             attachment.to_bytes() if attachment is not None else None)))
                sample = subscriber.try_recv()
        return samples + events

    def wait(self, timeout: float) -> list[tuple]:
        """What ``take`` returns, once something came or ``timeout`` seconds passed (then maybe nothing)."""
        got = self.take()
        now = time.monotonic()
        deadline = now + timeout
        while not got and now < deadline:
            if now < self._last_got + self.spin:
                os.sched_yield()
            else:
                time.sleep(min(self._nap, deadline - now))
                self._nap = min(self._nap * 1.5, self.max_nap)
            got = self.take()
            now = time.monotonic()
        if got:
            self._last_got, self._nap = now, self.nap
        return got

    def close(self) -> None:
        for *_, subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()


@dataclass
class Dropped:
    """Payloads that did not decode, per key, and the last reason (figures for the JSON and the logs)."""

    counts: dict[str, int] = field(default_factory=dict)
    last: str = ""

    def add(self, key: str, err: Exception) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1
        self.last = f"{key}: {err}"

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def to_dict(self) -> dict:
        return {"total": self.total, "per_key": dict(self.counts), "last": self.last}
