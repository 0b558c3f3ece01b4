"""The timing statistic the benchmarks share."""

import time


def best_of(fn, repeat: int) -> float:
    """Best of ``repeat`` timings in seconds, after one warm-up call: on a shared machine the
    minimum is the stable statistic (what timeit recommends); the median moves with other load."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)
