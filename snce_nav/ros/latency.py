"""Decision-latency figures (p50/p99) of a node, from wall-clock samples."""
from __future__ import annotations

import numpy as np


class LatencyStats:
    """Latency samples in seconds; ``summary_ms`` gives count, p50, p99 and max in milliseconds."""

    def __init__(self) -> None:
        self._samples: list[float] = []

    @property
    def count(self) -> int:
        return len(self._samples)

    def add(self, seconds: float) -> None:
        self._samples.append(float(seconds))

    def summary_ms(self) -> dict[str, float | int | None]:
        if not self._samples:
            return {"latency_count": 0, "latency_p50_ms": None, "latency_p99_ms": None, "latency_max_ms": None}
        ms = np.asarray(self._samples) * 1e3
        return {"latency_count": len(ms), "latency_p50_ms": float(np.percentile(ms, 50)),
                "latency_p99_ms": float(np.percentile(ms, 99)), "latency_max_ms": float(ms.max())}
