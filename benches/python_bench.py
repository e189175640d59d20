"""Python-side benchmarks, side by side in one run (`make bench-python`).

1. Batched `circumspect.linear_sum_assignment` vs a Python loop over SciPy, 4,096 10×10.
2. `BatchEnv` env-steps/s from Python, and the binding's share of each step (wall time of
   the Python call minus the time spent in the Rust core, `BatchEnv.core_seconds`).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.optimize

import circumspect as cs


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def bench_assignment(batch: int, n: int, repeats: int) -> None:
    rng = np.random.default_rng(0)
    costs = rng.random((batch, n, n)).astype(np.float32)
    ours = best_of(lambda: cs.linear_sum_assignment(costs), repeats)
    scipy_loop = best_of(lambda: [scipy.optimize.linear_sum_assignment(m) for m in costs], max(3, repeats // 5))
    print(
        f"assignment {batch}x{n}x{n} f32: circumspect {ours * 1e3:.2f} ms ({batch / ours / 1e6:.2f} M matrices/s), "
        f"SciPy loop {scipy_loop * 1e3:.2f} ms, ratio {scipy_loop / ours:.1f}x"
    )


def bench_env(num_envs: int, resolution: int, rounds: int) -> None:
    config = cs.SceneConfig(setup="occluder", resolution=resolution)
    env = cs.BatchEnv(num_envs, config=config, steps=14, seed=0)
    env.reset(seed=0)
    actions = np.arange(num_envs, dtype=np.int64) % env.n_actions
    wall = 0.0
    core = 0.0
    steps = 0
    for _ in range(rounds):
        for _ in range(env.steps - 1):
            start = time.perf_counter()
            env.step(actions)
            wall += time.perf_counter() - start
            core += env.core_seconds
            steps += num_envs
        env.reset()
    print(
        f"BatchEnv {num_envs} envs {resolution}x{resolution} ({env.source_info}): "
        f"{steps / wall:.0f} env-steps/s from Python, {steps / core:.0f} env-steps/s in the Rust core, "
        f"binding overhead {100 * (wall - core) / wall:.1f}% of a step"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=30, help="repetitions of the assignment batch")
    parser.add_argument("--rounds", type=int, default=5, help="episodes of 14 frames per env measured")
    parser.add_argument("--num-envs", type=int, default=64, help="envs of the BatchEnv")
    args = parser.parse_args()
    bench_assignment(4096, 10, args.repeats)
    bench_assignment(4096, 16, args.repeats)
    bench_env(args.num_envs, 128, args.rounds)


if __name__ == "__main__":
    main()
