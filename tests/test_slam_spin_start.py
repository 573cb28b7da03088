"""Issue 12: a start that cannot rotate the map (visnav.sim.mrclam_like, both estimators, MRCLAM settings).

A MRCLAM-like robot turns on the spot next to its start for a minute while its commanded-velocity
odometry over-turns, seeing only two landmarks next to the start (no baseline), then maps the rest of the
arena and sees the two again after about 170 s. Two slips, four seeds each:

* ``over-turn``: the odometry heading drifts by 46 degrees over the spin (the unseen sequence's 45);
* ``stall``: in the middle of the spin the robot stands still for 8 s while its command keeps turning (a
  sudden 100-degree slip no random-walk noise model explains), on top of the over-turn.

Measured on main before this change (same runs): the smoother left the maps rotated by 31-53 degrees
(over-turn) and 150-173 degrees (stall): landmarks 1 and 2 were never in its graph during the spin. The
EKF rotated three of the four stall maps by 41-55 degrees: both landmarks gated, then re-seeded at the
drifted heading. Both estimators run here with the MRCLAM settings, as on recorded data.
"""

from __future__ import annotations

import numpy as np
import pytest

from visnav.estimation import integrate_odometry
from visnav.eval import align_se2
from visnav.eval.metrics import ate
from visnav.geometry import wrap_angle
from visnav.pipelines.slam import MRCLAM_DEFAULTS, make_slam
from visnav.pipelines.slam_smoother import make_smoother, mrclam_smoother_settings
from visnav.sim.mrclam_like import SpinStartScenario, simulate_spin_start

SCENARIOS = {"over-turn": SpinStartScenario(), "stall": SpinStartScenario(stall_s=8.0)}
START_COV = np.diag([1e-6, 1e-6, 1e-6])


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def runs(request):
    sc = SCENARIOS[request.param]
    return [simulate_spin_start(sc, np.random.default_rng(seed)) for seed in range(4)]


def _map_rotation_deg(result, landmarks) -> float:
    ids, means, _ = result.landmark_arrays()
    return float(np.degrees(align_se2(means, np.array([landmarks[int(i)] for i in ids]))[2]))


def _run(estimator, run):
    return estimator.run(
        run.odometry,
        run.obs_t_s,
        run.obs_ids,
        run.obs_bearing_rad,
        start_pose=run.truth.poses[0],
        start_cov=START_COV,
        rng=np.random.default_rng(0),
    )


def test_the_scenario_has_that_slip_and_that_view(runs):
    for run in runs:
        dead = integrate_odometry(run.odometry, run.truth.poses[0])
        drift = np.degrees(
            wrap_angle(
                dead.interpolate([run.spin_end_s]).poses[0, 2]
                - run.truth.interpolate([run.spin_end_s]).poses[0, 2]
            )
        )
        assert abs(drift) > 30.0
        near = run.obs_ids <= 2
        t_near = run.obs_t_s[near]
        assert np.all(run.obs_t_s[~near] > run.spin_end_s)  # in the first minute, only landmarks 1 and 2
        assert not np.any((t_near > run.spin_end_s + 10.0) & (t_near < 165.0))  # then not until ~170 s
        assert np.any(t_near > 165.0)
        early = np.unique(t_near[t_near <= run.spin_end_s])
        assert np.hypot(*run.truth.interpolate(early).xy.T).max() < 0.01  # from the start only: no baseline


def test_the_smoother_does_not_leave_the_map_rotated(runs):
    """Measured (seeds 0-3): over-turn 1.0-2.7 degrees, stall 0.6-4.9 degrees; ATE 0.07-0.34 m."""
    for run in runs:
        sm = make_smoother(mrclam_smoother_settings())
        res = _run(sm, run)
        rotation = _map_rotation_deg(res, run.landmarks)
        error = ate(run.truth.interpolate(res.trajectory.t_s), res.trajectory, align=False).rmse_m
        assert abs(rotation) < 6.0, rotation
        assert error < 0.4, error
        # landmarks 1 and 2 entered the graph during the spin, from one place
        assert sm.graph_.registered_t_s[1] < 15.0 and sm.graph_.registered_t_s[2] < 15.0


def test_the_ekf_does_not_leave_the_map_rotated(runs):
    """Measured (seeds 0-3): over-turn 1.6-7.1 degrees, stall 1.4-6.8 degrees; no landmark re-seeded."""
    for run in runs:
        res = _run(make_slam(MRCLAM_DEFAULTS, "inverse-depth"), run)
        rotation = _map_rotation_deg(res, run.landmarks)
        assert res.stats.n_reseeded == 0  # the two landmarks were not re-anchored at the drifted heading
        assert abs(rotation) < 10.0, rotation
