"""What the benchmarks share: one percentile and one way to print a timing figure.

Imported by the scripts beside it (``python bench/x.py`` puts bench/ on the path);
``make bench`` skips files whose name starts with an underscore.
"""

from __future__ import annotations

import math
import statistics


def percentile(xs: list[float], q: float) -> float:
    """The nearest-rank q-th percentile (q in percent, 0 < q <= 100) of ``xs``."""
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(math.ceil(q / 100.0 * len(xs))) - 1))]


def report(name: str, samples: list[float], width: int = 28) -> None:
    """One line: count, median, p99 and max of wall times ``samples`` [s], in µs."""
    us = [s * 1e6 for s in samples]
    print(
        f"{name:<{width}} n={len(us):6d}  median {statistics.median(us):7.1f} us"
        f"  p99 {percentile(us, 99):7.1f} us  max {max(us):8.1f} us"
    )
