"""Tune the press's Cartesian stiffness and damping with the cross-entropy method.

Each candidate (k_y N/m, b_y N*s/m) is a real run of the multi-process stack through
qddhand.run_scenario; its cost is the steady force's error against --target-n plus its
ripple. Every iteration samples a Gaussian, keeps the elite and refits it.

    python examples/tune_gains.py --target-n 1.5 --iterations 4 --samples 6
"""

import argparse
import math
import random

import qddhand


def cost(k_y: float, b_y: float, target_n: float, seed: int) -> float:
    """|mean force - target| + its standard deviation, N (inf when the run failed)."""
    res = qddhand.run_scenario(
        "press",
        seed=seed,
        overrides={
            "duration_s": 1.5,
            "task.k_n_m": [100.0, k_y],
            "task.b_ns_m": [3.0, b_y],
            "success.target_n": target_n,
        },
    )
    if "force_mean_n" not in res.metrics:
        return math.inf
    return abs(res.metrics["force_mean_n"] - target_n) + res.metrics["force_std_n"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target-n", type=float, default=1.5, help="wanted steady force, N")
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--samples", type=int, default=6, help="runs per iteration")
    ap.add_argument("--elite", type=int, default=2, help="best runs kept per iteration")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if a.iterations < 1 or a.samples < 1 or not 1 <= a.elite <= a.samples:
        ap.error("need --iterations >= 1, --samples >= 1 and 1 <= --elite <= --samples")
    rng = random.Random(a.seed)
    mean, std = [100.0, 2.0], [60.0, 1.0]  # k_y N/m, b_y N*s/m
    best = (math.inf, mean)
    for it in range(a.iterations):
        pop = [[max(10.0, rng.gauss(mean[0], std[0])), max(0.2, rng.gauss(mean[1], std[1]))]
               for _ in range(a.samples)]  # fmt: skip
        scored = sorted((cost(k, b, a.target_n, a.seed), [k, b]) for k, b in pop)
        elite = [x for _, x in scored[: a.elite]]
        mean = [sum(x[i] for x in elite) / len(elite) for i in range(2)]
        std = [max(1e-3, math.sqrt(sum((x[i] - mean[i]) ** 2 for x in elite) / len(elite)))
               for i in range(2)]  # fmt: skip
        best = min(best, scored[0])
        print(f"iteration {it + 1}: best cost {scored[0][0]:.4f} N at k_y = {scored[0][1][0]:.1f}"
              f" N/m, b_y = {scored[0][1][1]:.2f} N*s/m")  # fmt: skip
    c, (k, b) = best
    print(f"best: k_y = {k:.1f} N/m, b_y = {b:.2f} N*s/m, cost {c:.4f} N "
          f"(k_y * 1 cm = {k * 0.01:.3f} N against {a.target_n} N)")  # fmt: skip


if __name__ == "__main__":
    main()
