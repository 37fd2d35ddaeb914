"""Cost of the live stability margin's set-up for a large substructure:
engine.stability.interface_stiffness through the modes, beside the n x n
solve at every one of the N_GRID frequencies (the reference, measured in
the same run), and how far apart they are.

    python bench/bench_interface_stiffness.py [--dofs 50 100 200] [--repeats 3]
"""
import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine import stability  # noqa: E402


def solve_each(M, C, K, j, w):
    A = K[None] - (w ** 2)[:, None, None] * M[None] + 1j * w[:, None, None] * C[None]
    e = np.zeros(M.shape[0], dtype=complex)
    e[j] = 1.0
    return 1.0 / np.linalg.solve(A, np.broadcast_to(e, (len(w), len(e)))[..., None])[..., 0][:, j]


def median_time(f, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dofs", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    w = np.geomspace(2 * math.pi * 0.01, math.pi / 1e-4, stability.N_GRID)   # dt = 0.1 ms, as case1
    print(f"{'DOFs':>5} {'modes, s':>10} {'solve each, s':>14} {'ratio':>7} {'max rel diff':>13}")
    for n in args.dofs:
        k, m = 1e3, 1e3
        K = np.diag(np.full(n, 2 * k)) - np.diag(np.full(n - 1, k), 1) - np.diag(np.full(n - 1, k), -1)
        M = np.diag(np.full(n, m))
        C = 0.01 * M + 0.001 * K
        t_modal, z_modal = median_time(lambda: stability.interface_stiffness(M, C, K, 0, w), args.repeats)
        t_solve, z_solve = median_time(lambda: solve_each(M, C, K, 0, w), args.repeats)
        diff = float(np.max(np.abs(z_modal - z_solve) / np.abs(z_solve)))
        print(f"{n:>5} {t_modal:>10.3f} {t_solve:>14.2f} {t_solve / t_modal:>6.0f}x {diff:>13.1e}")


if __name__ == "__main__":
    main()
