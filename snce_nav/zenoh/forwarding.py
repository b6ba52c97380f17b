"""The Zenoh side of the bridge node's forwarding: one publisher per DDS -> Zenoh topic and the counts.

No rclpy here: the node (``zenoh_bridge.node``) hands each DDS message's bytes to a ``ZenohOut``.
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field

import zenoh

from snce_nav.zenoh import dialect as zd


@dataclass
class Counters:
    """What the bridge forwarded and dropped, per fully qualified name (read and written under ``lock``)."""

    forwarded: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    last_error: dict[str, str] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def drop(self, name: str, why: str) -> None:
        with self.lock:
            self.dropped[name] = self.dropped.get(name, 0) + 1
            self.last_error[name] = why

    def as_json(self) -> str:
        with self.lock:
            return json.dumps({"forwarded": dict(self.forwarded), "dropped": dict(self.dropped),
                               "last_error": dict(self.last_error)}, sort_keys=True)


class ZenohOut:
    """One DDS -> Zenoh topic: its Zenoh publisher, the attachment's sequence and gid."""

    def __init__(self, session: zenoh.Session, key: str, gid: bytes, fq_name: str, counters: Counters,
                 express: bool) -> None:
        self.publisher = session.declare_publisher(key, express=express,
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
        self.gid = gid
        self.fq_name = fq_name
        self.sequence = 0
        self.counters = counters
        counters.forwarded[fq_name] = 0

    def __call__(self, data: bytes) -> None:
        self.sequence += 1
        self.publisher.put(data, attachment=zd.Attachment(self.sequence, time.time_ns(), self.gid).encode())
        self.counters.forwarded[self.fq_name] += 1  # only this (the spinning) thread writes it
