"""QoS profiles of the graph's topics (rclpy)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def reliable(depth: int) -> QoSProfile:
    """Reliable, volatile, KEEP_LAST ``depth``: the crowd state, commands and episode status."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched() -> QoSProfile:
    """Reliable, transient local, depth 1: the goal of the current episode, for late joiners."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def status_history() -> QoSProfile:
    """Reliable, transient local, depth STATUS_DEPTH: episode status, so a late listener still sees recent ends."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STATUS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


COMMAND_DEPTH = 10
STATUS_DEPTH = 100
