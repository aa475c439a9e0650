"""Run-time cost of controller.path on the default figure eight: at(s) and nearest().

Prints median and p99 in microseconds per call (one call per timing, perf_counter_ns),
for at(s) at random s, nearest() searching the whole path and nearest() in a ±1 m window
around the previous s (how a controller tracking its target would call it).
"""

from __future__ import annotations

import math
import random
import time

import numpy as np

from controller.path import figure_eight


def stats(samples_ns: list[int]) -> str:
    a = np.asarray(samples_ns, float) / 1e3
    return f"median {np.median(a):6.2f} us   p99 {np.percentile(a, 99):6.2f} us   (n={len(a)})"


def timed(fn, args_list: list[tuple]) -> list[int]:
    out = []
    clock = time.perf_counter_ns
    for args in args_list:
        t0 = clock()
        fn(*args)
        out.append(clock() - t0)
    return out


def main() -> None:
    path = figure_eight()
    rng = random.Random(1)
    print(f"path: {path!r}, table rows {len(path.table)}")

    s_values = [(rng.uniform(-path.length, 2 * path.length),) for _ in range(200_000)]
    timed(path.at, s_values[:10_000])  # warm-up
    print("at(s)                ", stats(timed(path.at, s_values)))

    # Points within 0.3 m of the path, as a robot near its target would be.
    pts = []
    for _ in range(5_000):
        s = rng.uniform(0, path.length)
        p = path.at(s)
        off = rng.uniform(-0.3, 0.3)
        pts.append((p.x - off * p.dy, p.y + off * p.dx, s))
    print("nearest(x, y)        ", stats(timed(path.nearest, [(x, y) for x, y, _ in pts])))
    win = [(x, y, s + rng.uniform(-0.1, 0.1), 1.0) for x, y, s in pts]
    print("nearest(x, y, s, 1.0)", stats(timed(path.nearest, win)))
    p0 = path.at(0.0)
    print(f"sanity: at(0) = ({p0.x:.3g}, {p0.y:.3g}), heading {math.degrees(p0.alpha):.2f} deg")


if __name__ == "__main__":
    main()
