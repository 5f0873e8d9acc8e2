"""Small streaming statistics for service telemetry."""

from __future__ import annotations

import numpy as np


class LatencyStats:
    """Keep the last ``capacity`` latencies (seconds) and summarise them in microseconds."""

    def __init__(self, capacity: int = 200_000) -> None:
        self._buf = np.zeros(capacity)
        self._n = 0

    def add(self, seconds: float) -> None:
        self._buf[self._n % self._buf.size] = seconds
        self._n += 1

    def values(self) -> np.ndarray:
        return self._buf[: min(self._n, self._buf.size)].copy()

    def summary_us(self) -> dict[str, int]:
        v = self.values()
        if v.size == 0:
            return {}
        q = np.quantile(v, [0.5, 0.99, 0.999]) * 1e6
        return {
            "latency_n": int(self._n),
            "latency_p50_us": int(round(q[0])),
            "latency_p99_us": int(round(q[1])),
            "latency_p999_us": int(round(q[2])),
            "latency_max_us": int(round(v.max() * 1e6)),
        }
