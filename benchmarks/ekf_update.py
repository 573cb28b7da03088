"""One bearing update of the EKF: visnav vs two dense textbook updates vs the BLAS floor.

(a) ours   : ``EKF.update`` with a :class:`BearingModel` (sparse H; the full symmetric matrix for
             small states; for large ones the lower triangle, with up to ``DEFERRED_RANK`` updates
             held and folded in by one ``dsyrk``). ``ours_rank1`` is the same filter folding every
             update at once (``deferred_rank=1``: one in-place ``dsyr`` per update).
(b) dense  : the whole update as PythonRobotics and FilterPy write it: h(x), a full 1 x n H,
             ``K = P H^T S^-1``, ``P <- (I - K H) P`` (O(n^3)).
(c) dense2 : the competent dense update, same h(x) and full H, ``P <- P - K (P H^T)^T`` then
             symmetrised (O(n^2) with n x n temporaries).
(d) floor  : ``scipy.linalg.blas.dsyr`` alone on the same n x n P, in place: the memory traffic
             any exact covariance update must make (no model, no gain).

(a)-(c) do the same work: evaluate the model, compute the gain, update mean and covariance.
Targets (issue 11): ``ours_over_floor <= 1.2`` at N = 1000 and ``dense_over_ours >= 2`` at N = 12.

Run: ``make bench`` or ``python benchmarks/ekf_update.py [--sizes 12 100 1000]``.
All are timed in the same process; ours and each other method alternate so that both see the same
cache and machine state. We print medians. For large states, where updates are deferred, ours and the
floor are timed over streams of :data:`STREAM` calls (the median stream time divided by its length), so
that the folds inside a stream are paid: a per-call median would hide them.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from scipy.linalg import blas
from threadpoolctl import threadpool_limits

from visnav.estimation import EKF, BearingModel
from visnav.estimation.ekf import DEFERRED_RANK, DENSE_MAX_N
from visnav.estimation.reference import dense_update

#: Calls per timed stream for large states: a multiple of ``DEFERRED_RANK``, so that every stream holds
#: the same number of folds.
STREAM = 4 * DEFERRED_RANK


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


def _make_ekf(x, P, deferred_rank: int = DEFERRED_RANK):
    ekf = EKF(x[:3], P[:3, :3], deferred_rank=deferred_rank)
    for i in range((x.size - 3) // 2):
        s = 3 + 2 * i
        ekf.add_landmark(i, x[s : s + 2], P[s : s + 2, s : s + 2], cross_cov=P[s : s + 2, :s])
    return ekf


def _textbook_update(x, P, z, model, s: int, symmetric_form: bool):
    """The whole update written densely: model, full H, gain, mean and covariance."""
    robot, landmark = x[:3], x[s : s + 2]
    nu = model.residual(z, model.predict(robot, landmark))
    H = np.zeros((1, x.size))
    H[:, :3], H[:, s : s + 2] = model.jacobians(robot, landmark)
    if not symmetric_form:
        return dense_update(x, P, nu, H, model.noise_cov())
    PHt = P @ H.T
    K = PHt @ np.linalg.inv(H @ PHt + model.noise_cov())
    P_new = P - K @ PHt.T
    return x + K @ nu, 0.5 * (P_new + P_new.T)


def bench(n_landmarks: int, rng: np.random.Generator) -> dict[str, float]:
    x, P = _problem(n_landmarks, rng)
    model = BearingModel(sigma_rad=np.deg2rad(1.0))
    ekf = _make_ekf(x, P)
    lm = n_landmarks // 2
    s = 3 + 2 * lm
    z = model.predict(x[:3], x[s : s + 2]) + 0.001

    P_f = np.asfortranarray(P)
    v = rng.normal(size=x.size) * 1e-6
    big = x.size > 1000
    calls = STREAM if x.size > DENSE_MAX_N else 1

    def stream(filt: EKF):
        def run() -> None:
            for _ in range(calls):
                filt.update(z, model, landmark_id=lm)

        return run

    ours, ours_rank1 = stream(ekf), stream(_make_ekf(x, P, deferred_rank=1))

    def floor() -> None:
        for _ in range(calls):
            blas.dsyr(-1.0, v, lower=1, a=P_f, overwrite_a=1)

    def per_call(fn_a, fn_b, min_total_s: float, calls_b: int = calls) -> tuple[float, float]:
        t_a, t_b = _interleaved_medians_s(fn_a, fn_b, min_total_s=min_total_s)
        return t_a / calls, t_b / calls_b

    t_ours, t_floor = per_call(ours, floor, 4.0 if big else 0.6)
    t_rank1, t_floor1 = per_call(ours_rank1, floor, 4.0 if big else 0.6)
    # one dense call beside one stream of ours: a stream of dense updates at N = 1000 would take 32 s
    t_ours_b, t_dense = per_call(
        ours, lambda: _textbook_update(x, P, z, model, s, False), 3.0 if big else 0.6, calls_b=1
    )
    t_ours_c, t_dense2 = per_call(
        ours, lambda: _textbook_update(x, P, z, model, s, True), 2.0 if big else 0.6, calls_b=1
    )
    return {
        "ours_ms": t_ours * 1e3,
        "ours_rank1_ms": t_rank1 * 1e3,
        "ours_rank1_over_floor": t_rank1 / t_floor1,
        "floor_ms": t_floor * 1e3,
        "dense_ms": t_dense * 1e3,
        "dense2_ms": t_dense2 * 1e3,
        # each ratio from the pair timed side by side
        "ours_over_floor": t_ours / t_floor,
        "dense_over_ours": t_dense / t_ours_b,
        "dense2_over_ours": t_dense2 / t_ours_c,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[12, 100, 1000], help="numbers of landmarks")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    # one BLAS thread for every method: an EKF update is sequential, and idle BLAS threads spinning
    # after one call would slow the next method's call when they alternate
    threadpool_limits(1)
    print(
        f"# machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()} "
        f"numpy {np.__version__}"
    )
    for n in args.sizes:
        r = bench(n, rng)
        print(
            f"N={n} ours_ms={r['ours_ms']:.4f} dense_ms={r['dense_ms']:.4f} dense2_ms={r['dense2_ms']:.4f} "
            f"floor_ms={r['floor_ms']:.4f} ours_over_floor={r['ours_over_floor']:.2f} "
            f"dense_over_ours={r['dense_over_ours']:.2f} dense2_over_ours={r['dense2_over_ours']:.2f} "
            f"ours_rank1_ms={r['ours_rank1_ms']:.4f} ours_rank1_over_floor={r['ours_rank1_over_floor']:.2f}"
        )


if __name__ == "__main__":
    main()
