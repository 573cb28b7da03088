"""One bearing update of the EKF: visnav vs the dense textbook update vs the BLAS floor.

(a) ours   : ``EKF.update`` with a :class:`BearingModel` (sparse H, in-place ``dsyr``).
(b) dense  : ``(I - K H) P`` with a full 1 x n H, as PythonRobotics and FilterPy do.
(c) floor  : ``scipy.linalg.blas.dsyr`` alone on the same n x n P, in place: the memory traffic
             any exact covariance update must make.

Run: ``make bench`` or ``python benchmarks/ekf_update.py [--sizes 12 100 1000]``.
All three are timed in the same process; (a) and (c) alternate call by call so that both see the
same cache and memory-bandwidth state. We print medians.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from scipy.linalg import blas

from visnav.estimation import EKF, BearingModel
from visnav.estimation.reference import dense_update


def _median_time_s(fn, min_total_s: float = 0.3, max_reps: int = 20000) -> float:
    fn()  # warm up
    times = []
    start = time.perf_counter()
    while len(times) < max_reps and (time.perf_counter() - start < min_total_s or len(times) < 5):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _interleaved_medians_s(fn_a, fn_b, min_total_s: float = 0.6) -> tuple[float, float]:
    """Median times of ``fn_a`` and ``fn_b`` run alternately, so both see the same machine state."""
    fn_a(), fn_b()
    ta, tb = [], []
    start = time.perf_counter()
    while time.perf_counter() - start < min_total_s or len(ta) < 5:
        t0 = time.perf_counter()
        fn_a()
        t1 = time.perf_counter()
        fn_b()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
        if len(ta) >= 20000:
            break
    return float(np.median(ta)), float(np.median(tb))


def _problem(n_landmarks: int, rng: np.random.Generator):
    n = 3 + 2 * n_landmarks
    A = rng.normal(size=(n, n))
    P = A @ A.T / n + np.eye(n)
    x = np.concatenate([[0.0, 0.0, 0.1], rng.uniform(-8, 8, 2 * n_landmarks)])
    return x, P


def _make_ekf(x, P):
    ekf = EKF(x[:3], P[:3, :3])
    for i in range((x.size - 3) // 2):
        s = 3 + 2 * i
        ekf.add_landmark(i, x[s : s + 2], P[s : s + 2, s : s + 2], cross_cov=P[s : s + 2, :s])
    return ekf


def bench(n_landmarks: int, rng: np.random.Generator) -> dict[str, float]:
    x, P = _problem(n_landmarks, rng)
    model = BearingModel(sigma_rad=np.deg2rad(1.0))
    ekf = _make_ekf(x, P)
    lm = n_landmarks // 2
    z = model.predict(x[:3], x[3 + 2 * lm : 5 + 2 * lm]) + 0.001

    P_f = np.asfortranarray(P)
    v = rng.normal(size=x.size) * 1e-6
    ours, floor = _interleaved_medians_s(
        lambda: ekf.update(z, model, landmark_id=lm),
        lambda: blas.dsyr(-1.0, v, lower=1, a=P_f, overwrite_a=1),
    )

    H = np.zeros((1, x.size))
    s = 3 + 2 * lm
    H[:, :3], H[:, s : s + 2] = model.jacobians(x[:3], x[s : s + 2])
    R = model.noise_cov()
    nu = model.residual(z, model.predict(x[:3], x[s : s + 2]))
    dense = _median_time_s(lambda: dense_update(x, P, nu, H, R), min_total_s=1.0 if x.size > 1000 else 0.3)
    return {"ours_ms": ours * 1e3, "dense_ms": dense * 1e3, "floor_ms": floor * 1e3}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[12, 100, 1000], help="numbers of landmarks")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    print(
        f"# machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()} "
        f"numpy {np.__version__}"
    )
    for n in args.sizes:
        r = bench(n, rng)
        print(
            f"N={n} ours_ms={r['ours_ms']:.4f} dense_ms={r['dense_ms']:.4f} floor_ms={r['floor_ms']:.4f} "
            f"ours_over_floor={r['ours_ms'] / r['floor_ms']:.2f} "
            f"dense_over_ours={r['dense_ms'] / r['ours_ms']:.1f}"
        )


if __name__ == "__main__":
    main()
