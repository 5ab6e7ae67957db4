"""Bounded statistics of a sampled quantity (loop lateness, latency), pure.

A process that runs for hours must not keep every sample: ``BoundedStats``
keeps a count, the sum, the maximum and a fixed histogram (resolution
``bin_s``, up to ``max_s``; larger values land in the last bin), so its
memory is constant and its percentiles are exact to one bin.
"""

from __future__ import annotations

import bisect
import itertools
import math


class BoundedStats:
    """Count, mean, max and percentiles of non-negative samples in O(1) memory.

    bin_s: histogram resolution (s); max_s: values above it count in the last bin
    (the maximum is still exact). Negative samples count as 0 (early, not late).
    """

    def __init__(self, bin_s: float = 1e-4, max_s: float = 1.0) -> None:
        if not (bin_s > 0 and max_s > bin_s):
            raise ValueError(f"BoundedStats: need 0 < bin_s < max_s, got {bin_s!r}, {max_s!r}")
        self.bin_s = float(bin_s)
        # A list, not an array: add runs a few times per control tick, where a numpy
        # scalar update costs several times a list's.
        self.counts = [0] * (math.ceil(max_s / bin_s) + 1)
        self._last = len(self.counts) - 1
        self.count = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, value: float) -> None:
        """Count one sample, s. NaN samples are ignored."""
        if value != value:  # NaN
            return
        v = float(value) if value > 0.0 else 0.0
        index = int(v / self.bin_s)
        self.counts[index if index < self._last else self._last] += 1
        self.count += 1
        self.total += v
        if v > self.max:
            self.max = v

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100), s: the upper edge of its bin (0 when empty)."""
        if self.count == 0:
            return 0.0
        rank = max(1, math.ceil(q / 100.0 * self.count))
        index = bisect.bisect_left(list(itertools.accumulate(self.counts)), rank)
        return min((index + 1) * self.bin_s, self.max)

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else 0.0


__all__ = ["BoundedStats"]
