"""SciPy reference for `crates/assignment/benches/assignment.rs`: a Python loop of
`scipy.optimize.linear_sum_assignment(m)` over the bench's own matrices (4,096 f32 n×n,
uniform in [0, 1), the same SplitMix64 stream and seeds), best of 15 batches.

`python crates/assignment/benches/assignment_scipy.py` (with SciPy and NumPy installed, e.g. `.venv`).
"""

from __future__ import annotations

import time

import numpy as np
import scipy
import scipy.optimize

BATCH = 4096


def random_costs(n: int, seed: int) -> np.ndarray:
    """`[BATCH, n, n]` float32, as `random_costs` in the Rust bench."""
    k = np.arange(1, BATCH * n * n + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = np.uint64(seed) + k * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z ^= z >> np.uint64(31)
    return ((z >> np.uint64(40)).astype(np.float32) / np.float32(1 << 24)).reshape(BATCH, n, n)


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    for n in (10, 16):
        costs = random_costs(n, 0xA551_6E00 + n)
        solve = scipy.optimize.linear_sum_assignment
        seconds = best_of(lambda costs=costs, solve=solve: [solve(m) for m in costs], 15)
        print(
            f"{n}x{n}: SciPy loop {seconds * 1e3:.2f} ms per {BATCH} matrices "
            f"(SciPy {scipy.__version__}, NumPy {np.__version__})"
        )


if __name__ == "__main__":
    main()
