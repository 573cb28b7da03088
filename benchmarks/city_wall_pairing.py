"""Where the city route's wall observations go: what each one really is, and why it is not paired.

Runs the route of ``visnav localize --world city`` (the same city, seed, prior and image noise as
:func:`visnav.pipelines.city.city_route`) and, after each frame's association, labels every wall the
front end returned with the truth (evaluation only; the filter never sees it):

* **source**: the world prism the wall's columns see at the true pose at the observed range (the
  majority over nine columns): a *mapped* building (and which of its map walls: the one the
  observed points lie on, after the building's true offset), an *unmapped* building, an
  *occluder* (tree crown or trunk, vehicle) or *nothing* (no wall within 150 m);
* **outcome**: paired with the true map wall, with a map wall on its line (the same measurement),
  with another wall of the same building, with another building, or not paired;
* for an unpaired mapped wall, the **first reason** in this order: not among the JCBB's observations
  (the ``max_assoc_walls`` cap), the true wall not among the candidates (out of the predicted range
  or pre-gated out at the estimate), inconsistent *at the truth* (its NIS at the true pose and
  offset above the 99% gate: the observation or its noise model is wrong), vetoed at the truth by
  :meth:`RoughMapLocalizer.admissible`, outside the 99% gate at the estimate (the prior's fault),
  or none of these (the joint search left it out).

Prints the counts, the NIS at the truth of the mapped walls (median and 90th percentile) and the
depth error of the observed wall points against the true hit.

Run: ``.venv/bin/python benchmarks/city_wall_pairing.py --map
../shared/datasets/osm/karlsruhe_kitti_2011_09_26_drive_0005.osm --seed 1 --frames 100``
(the tune city's route of ``runs/city-route-karlsruhe``; about 3 min on the 2-core development VM).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from visnav.estimation.ekf import chi2_gate
from visnav.geometry import ray_segment_intersection, wrap_angle
from visnav.localization.association import iterated_update
from visnav.pipelines.city import CityCalibration, _city_from_task, _predict, city_frontend
from visnav.sim.city import KIND_BUILDING, KIND_CROWN, KIND_TRUNK, KIND_VEHICLE, render_city_stereo

N_COLUMNS = 9
OCCLUDER_NAMES = {KIND_CROWN: "tree crown", KIND_TRUNK: "tree trunk", KIND_VEHICLE: "vehicle"}


def wall_points(obs, pose: np.ndarray, cam) -> tuple[np.ndarray, np.ndarray]:
    """Columns (principal-point relative) across the observed span and the world points the fitted
    disparity line puts there, seen from ``pose``."""
    u = np.linspace(obs.u_min, obs.u_max, N_COLUMNS)
    depth = cam.focal_px * cam.baseline_m / np.maximum(obs.alpha + obs.beta * u, 1e-3)
    fwd = np.array([np.cos(pose[2]), np.sin(pose[2])])
    right = np.array([np.sin(pose[2]), -np.cos(pose[2])])
    return u, pose[:2] + depth[:, None] * fwd + (depth * u / cam.focal_px)[:, None] * right


def true_source(world, pose: np.ndarray, u: np.ndarray, pts: np.ndarray, cam) -> tuple[int, np.ndarray]:
    """The prism the columns ``u`` see at the observed range from ``pose`` (the majority over the
    columns; -1: none) and the hit points. Along each column's ray the first prism hit within
    ``1.5 m + Z^2 / f b x 1 px`` of the observed range ``Z`` counts (a tree crown or a parked vehicle
    in front of a facade is seen only in some rows); where none is, the first building hit."""
    segs, owner = world.segments()
    near = np.flatnonzero(np.hypot(*(segs[:, :2] - pose[:2]).T) < 160.0)
    segs, owner = segs[near], owner[near]
    ang = pose[2] - np.arctan(u / cam.focal_px)
    observed = np.hypot(*(pts - pose[:2]).T)
    tol = 1.5 + observed**2 / (cam.focal_px * cam.baseline_m)
    prisms = np.unique(owner)
    dist = np.stack([ray_segment_intersection(pose[:2], ang, segs[owner == k]) for k in prisms])  # (P, K)
    building = world.kinds[prisms] == KIND_BUILDING
    hits, owners = [], []
    for c in range(len(ang)):
        d = dist[:, c]
        at_range = np.flatnonzero(np.abs(d - observed[c]) <= tol[c])
        pool = at_range if at_range.size else np.flatnonzero(building & np.isfinite(d))
        if pool.size == 0 or d[pool].min() >= 150.0:
            owners.append(-1)
            hits.append(np.full(2, np.nan))
            continue
        j = pool[np.argmin(d[pool])]
        owners.append(int(prisms[j]))
        hits.append(pose[:2] + d[j] * np.array([np.cos(ang[c]), np.sin(ang[c])]))
    return Counter(owners).most_common(1)[0][0], np.array(hits)


def true_map_wall(loc, b: int, offset: np.ndarray, pts: np.ndarray, pose: np.ndarray) -> int:
    """The map wall of building ``b`` (moved by its true offset) that faces ``pose`` and that the
    points ``pts`` lie closest to (mean absolute distance to its line)."""
    best, best_d = -1, np.inf
    for w in loc.rough_map.walls:
        if w.building != b:
            continue
        ends = loc._moved(b, np.vstack([w.p1_xy, w.p2_xy]), offset)
        t = ends[1] - ends[0]
        n = np.array([t[1], -t[0]]) / np.hypot(*t)
        if n @ (pose[:2] - ends[0]) <= 0:
            continue
        s = np.clip((pts - ends[0]) @ t / (t @ t), -0.2, 1.2)
        d = float(np.mean(np.hypot(*(pts - ends[0] - s[:, None] * t).T)))
        if d < best_d:
            best, best_d = w.wall_id, d
    return best


def on_line(loc, a: int, b: int, tol_m: float = 1.0, tol_deg: float = 5.0) -> bool:
    """Whether map walls ``a`` and ``b`` lie on one line (parallel within ``tol_deg``, each end of
    ``a`` within ``tol_m`` of ``b``'s line): the same wall measurement ``(alpha, beta)`` either way."""
    wa, wb = loc.rough_map.walls[a], loc.rough_map.walls[b]
    if abs(wrap_angle(2.0 * (wa.theta_b_rad - wb.theta_b_rad))) > np.deg2rad(2.0 * tol_deg):
        return False
    t = wb.p2_xy - wb.p1_xy
    n = np.array([-t[1], t[0]]) / np.hypot(*t)
    return bool(np.all(np.abs((np.vstack([wa.p1_xy, wa.p2_xy]) - wb.p1_xy) @ n) <= tol_m))


def describe(loc, paired: int, true: int, obs, pts: np.ndarray, truth: np.ndarray) -> str:
    wa, wb = loc.rough_map.walls[paired], loc.rough_map.walls[true]
    dth = np.rad2deg(wrap_angle(wa.theta_b_rad - wb.theta_b_rad))
    rng = np.hypot(*(pts.mean(axis=0) - truth[:2]))
    return (
        f"true wall {true} (L {wb.length_m:.1f} m), paired {paired} (L {wa.length_m:.1f} m), "
        f"dtheta {dth:.0f} deg, range {rng:.1f} m, columns {obs.u_min:.0f}..{obs.u_max:.0f}"
    )


def nis_at(p, pose: np.ndarray, offset: np.ndarray) -> float:
    model = p.make(pose)
    r = model.residual(p.z, model.predict(pose, offset))
    return float(r @ np.linalg.solve(model.noise_cov(), r))


def search_fate(loc, p, row, obs) -> str:
    """Why the joint search may have left out the true pairing ``p``: its individual iterated test
    from the prior (as :func:`~visnav.localization.association.jcbb` makes it), its rank among the
    observation's individually compatible candidates (``max_candidates``), its veto at its own
    solution; else the joint test with the frame's other pairings."""
    gate = chi2_gate(loc.gate_probability, 2)
    d2 = {}
    for q in row:
        x0, P0, slots = loc._substate([q.building])
        r = iterated_update(x0, P0, slots, [q])
        if r is not None and r.d2 <= gate:
            d2[q.feature_id] = (r.d2, r, slots[q.building])
    if p.feature_id not in d2:
        return "outside the gate from the prior"
    rank = sorted(v[0] for v in d2.values()).index(d2[p.feature_id][0])
    if loc.max_candidates is not None and rank >= loc.max_candidates:
        return f"ranked below the {loc.max_candidates} most compatible"
    _, r, s = d2[p.feature_id]
    if not loc.admissible(p, obs, r.x[:3], r.x[s : s + 3], r.P[:3, :3]):
        return "vetoed at its own solution"
    return "not jointly compatible with the chosen pairings"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rig", default="paper-small")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--walls", default="{}", help="JSON overrides of the front end's WallExtractor")
    ap.add_argument("--verbose", action="store_true", help="print every wrong pairing of a mapped wall")
    args = ap.parse_args()
    task = {"map": args.map, "route": None, "seed": args.seed, "rig": args.rig, "frame_every_m": 5.0}
    rough, city, rig = _city_from_task(task)
    calib = CityCalibration.load()
    gt, odo, world = city.ground_truth, city.odometry, city.world
    r_prior, r_img = np.random.default_rng([args.seed, 3]).spawn(2)
    P0 = np.diag([1.0, 1.0, np.deg2rad(3.0) ** 2])
    loc = calib.localizer(rough, rig)
    loc.start(r_prior.multivariate_normal(gt.poses[0], P0), P0)
    front, cam = city_frontend(rig), rig.camera
    for k, v in json.loads(args.walls).items():
        setattr(front.walls, k, v)
    front.walls._check()
    errors = []
    gate2 = chi2_gate(0.99, 2)
    source, outcome, reason = Counter(), Counter(), Counter()
    truth_nis, depth_err = [], []
    last = 0
    for n in city.frame_steps[: args.frames]:
        _predict(loc, odo, last, int(n))
        last = int(n)
        truth = gt.poses[n]
        left, right = render_city_stereo(world, truth, rig, r_img)
        f = front.process(left, right, r_img)
        corners = f.corners
        limit = loc.corner_max_position_std_m
        if limit is not None and corners and loc.position_std_m() > limit:
            corners = ()
        cands = loc.frame_candidates(f.walls, f.vanishing_points, corners)
        pregate, loc.pregate_spread_m = loc.pregate_spread_m, 0.0
        loose = loc.frame_candidates(f.walls, (), ())
        loc.pregate_spread_m = pregate
        a = loc.associate(f.walls, f.vanishing_points, corners)
        in_search = set(np.argsort([-w.n_inliers for w in f.walls], kind="stable")[: loc.max_assoc_walls])
        for i, obs in enumerate(f.walls):
            u, pts = wall_points(obs, truth, cam)
            prism, hits = true_source(world, truth, u, pts, cam)
            b = int(world.map_index[prism]) if prism >= 0 else -1
            kind = (
                "nothing" if prism < 0
                else OCCLUDER_NAMES[int(world.kinds[prism])] if world.kinds[prism] != KIND_BUILDING
                else "unmapped" if b < 0
                else "mapped"
            )
            source[kind] += 1
            paired = a.walls[i]
            if kind != "mapped":
                outcome[f"{kind}: {'paired' if paired is not None else 'not paired'}"] += 1
                continue
            depth_err.extend(np.hypot(*(pts - hits).T)[np.all(np.isfinite(hits), axis=1)].tolist())
            offset = world.offsets[b]
            wid = true_map_wall(loc, b, offset, pts, truth)
            if paired is not None:
                label = (
                    "true wall" if paired.feature_id == wid
                    else "a wall on the true wall's line" if on_line(loc, paired.feature_id, wid)
                    else "same building, other wall" if paired.building == b
                    else "other building"
                )
                outcome[f"mapped: paired with {label}"] += 1
                if args.verbose and label not in ("true wall", "a wall on the true wall's line"):
                    what = describe(loc, paired.feature_id, wid, obs, pts, truth)
                    print(f"  frame {n} obs {i}: {label}; {what}")
                continue
            outcome["mapped: not paired"] += 1
            mine = [p for p in cands["wall"][i] if p.feature_id == wid]
            if i not in in_search:
                reason["max_assoc_walls cap"] += 1
                continue
            if not mine:
                ungated = [q for q in loose["wall"][i] if q.feature_id == wid]
                reason["true wall pre-gated out" if ungated else "true wall beyond the predicted range"] += 1
                continue
            p = mine[0]
            d2 = nis_at(p, truth, offset)
            truth_nis.append(d2)
            if d2 > gate2:
                reason["inconsistent at the truth"] += 1
            elif not loc.admissible(p, obs, truth, offset, np.zeros((3, 3))):
                reason["vetoed at the truth"] += 1
            else:
                reason[f"joint search: {search_fate(loc, p, cands['wall'][i], obs)}"] += 1
        loc.apply("wall", a.walls, start=a.solution)
        loc.apply("vanishing_point", a.vanishing_points, start=a.solution)
        loc.apply("corner", a.corners, start=a.solution)
        errors.append(float(np.hypot(*(loc.pose[:2] - truth[:2]))))
    total = sum(source.values())
    print(f"map={rough.name} seed={args.seed} frames={min(args.frames, len(city.frame_steps))} walls={total}")
    for name, counter in (("source", source), ("outcome", outcome), ("unpaired mapped, reason", reason)):
        for k, v in sorted(counter.items(), key=lambda kv: -kv[1]):
            print(f"{name}: {k} = {v}")
    print(f"frame_position_rmse_m={np.sqrt(np.mean(np.square(errors))):.3f} max={max(errors):.2f}")
    if truth_nis:
        q = np.percentile(truth_nis, [50, 90])
        print(f"nis_at_truth_unpaired_mapped median={q[0]:.2f} p90={q[1]:.2f} gate99={gate2:.2f}")
    if depth_err:
        q = np.percentile(depth_err, [50, 90])
        print(f"wall_point_error_m median={q[0]:.2f} p90={q[1]:.2f}")


if __name__ == "__main__":
    main()
