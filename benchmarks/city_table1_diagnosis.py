"""Why the truth falls outside the 95% ellipse in the city's Table 1: each start's pairings, labelled.

Runs the Table 1 starts of ``visnav localize --world city`` (the same city, view, seeds, prior and
image noise as :func:`visnav.pipelines.city.table1_task`) and for each start prints the prior's
error, the final error and std, whether the truth is inside the final 95% ellipse, and what each wall
observation of the view really is and what it was paired with (the labels of
``benchmarks/city_wall_pairing.py``: the true map wall, a wall on its line, another wall of the same
building, another building; an unmapped building or an occluder). Evaluation only: the filter never
sees the truth. At the end: the starts outside the ellipse by what their pairings were, and the NIS
of every pairing at the true pose and building offset (the 99% gate: 9.21).

Run: ``.venv/bin/python benchmarks/city_table1_diagnosis.py --map
../shared/datasets/osm/karlsruhe_kitti_2011_09_26_drive_0005.osm --seed 1 --starts 10``
(the tune city's Table 1 of ``visnav localize --world city --seed 1 --starts 10``); ``--localizer
'{"vp_facade_tol_px": null}'`` runs it with localiser options changed (here: the VP facade rule off).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import replace

import numpy as np

from city_wall_pairing import OCCLUDER_NAMES, nis_at, on_line, true_map_wall, true_source, wall_points
from visnav.geometry import wrap_angle
from visnav.pipelines.city import (
    CHI2_95,
    PAPER_PRIOR_STD,
    TABLE1_LABELS,
    CityCalibration,
    _city_from_task,
    city_frontend,
    table1_view,
)
from visnav.sim.city import KIND_BUILDING, render_city_stereo


def label_walls(loc, world, walls, pairings, truth, cam) -> list[tuple[str, float]]:
    """Per observed wall: what it is and what it was paired with, and the pairing's NIS at the truth."""
    out = []
    for obs, paired in zip(walls, pairings, strict=True):
        u, pts = wall_points(obs, truth, cam)
        prism, _ = true_source(world, truth, u, pts, cam)
        b = int(world.map_index[prism]) if prism >= 0 else -1
        if prism < 0 or world.kinds[prism] != KIND_BUILDING or b < 0:
            kind = (
                "nothing" if prism < 0
                else OCCLUDER_NAMES[int(world.kinds[prism])] if world.kinds[prism] != KIND_BUILDING
                else "unmapped building"
            )
            out.append((f"{kind}: {'paired' if paired is not None else 'not paired'}", np.nan))
            continue
        if paired is None:
            out.append(("mapped: not paired", np.nan))
            continue
        wid = true_map_wall(loc, b, world.offsets[b], pts, truth)
        label = (
            "true wall" if paired.feature_id == wid
            else "a wall on the true wall's line" if on_line(loc, paired.feature_id, wid)
            else "same building, other wall" if paired.building == b
            else "other building"
        )
        offset = world.offsets[paired.building]
        out.append((f"mapped: paired with {label}", nis_at(paired, truth, offset)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rig", default="paper-small")
    ap.add_argument("--starts", type=int, default=10)
    ap.add_argument(
        "--localizer", default="{}", help="JSON overrides of the localiser's options (a dataclass)"
    )
    args = ap.parse_args()
    overrides = json.loads(args.localizer)
    task = {"map": args.map, "route": None, "seed": args.seed, "rig": args.rig, "frame_every_m": 5.0}
    rough, city, rig = _city_from_task(task)
    calib = CityCalibration.load()
    frame = table1_view(city, rig)
    cam = rig.camera
    outside, every_nis = Counter(), []
    print(f"map={rough.name} seed={args.seed} view frame={frame}")
    for k in range(args.starts):
        r_j, r_img, r_prior = np.random.default_rng([args.seed, 1, k]).spawn(3)  # as table1_once
        true = city.ground_truth.poses[city.frame_steps[frame]].copy()
        true = true + np.array([r_j.normal(0, 1.0), r_j.normal(0, 1.0), np.deg2rad(r_j.normal(0, 3.0))])
        left, right = render_city_stereo(city.world, true, rig, r_img)
        f = city_frontend(rig).process(left, right, r_img)
        P0 = np.diag([PAPER_PRIOR_STD[0] ** 2, PAPER_PRIOR_STD[1] ** 2, np.deg2rad(PAPER_PRIOR_STD[2]) ** 2])
        mean0 = r_prior.multivariate_normal(true, P0)
        loc = replace(calib.localizer(city.rough, rig), **overrides)
        loc.start(mean0, P0, TABLE1_LABELS[0])
        vps = sorted(f.vanishing_points, key=lambda v: -(v.segment.u1 - v.segment.u0))[:2]
        a = loc.associate(f.walls, vps, f.corners)
        labels = label_walls(loc, city.world, f.walls, a.walls, true, cam)
        loc.fuse_in_rows(f.walls, vps, f.corners, TABLE1_LABELS[1:])
        e = loc.pose - true
        e[2] = wrap_angle(e[2])
        P = loc.pose_cov
        d2 = float(e[:2] @ np.linalg.solve(P[:2, :2], e[:2]))
        inside = d2 <= CHI2_95[2]
        e0 = mean0 - true
        std = np.sqrt(np.diag(P))
        print(
            f"start {k}: prior error ({e0[0]:+.1f}, {e0[1]:+.1f} m, "
            f"{np.rad2deg(wrap_angle(e0[2])):+.1f} deg) "
            f"final error ({e[0]:+.1f}, {e[1]:+.1f} m, {np.rad2deg(e[2]):+.1f} deg) "
            f"std ({std[0]:.1f}, {std[1]:.1f} m, {np.rad2deg(std[2]):.1f} deg) d2={d2:.1f} "
            f"{'inside' if inside else 'OUTSIDE'}"
        )
        for rec in loc.history[1:]:
            er = rec.mean - true
            sd = rec.std
            print(
                f"  after {rec.label}: error ({er[0]:+.1f}, {er[1]:+.1f} m, "
                f"{np.rad2deg(wrap_angle(er[2])):+.1f} deg)"
                f" std ({sd[0]:.1f}, {sd[1]:.1f} m, {np.rad2deg(sd[2]):.1f} deg)"
            )
        for j, (obs, p) in enumerate(zip(vps, a.vanishing_points, strict=True)):
            seg = obs.segment
            head = (
                f"  vp {j}: columns {seg.u0:.0f}..{seg.u1:.0f}, sigma {np.rad2deg(obs.sigma_rad):.1f} deg, "
                f"facade disparity {obs.disparity_px:.2f} px"
            )
            lo, hi = seg.u0 - cam.cx_px, seg.u1 - cam.cx_px
            for i, w_obs in enumerate(f.walls):
                a_lo, a_hi = max(lo, w_obs.u_min), min(hi, w_obs.u_max)
                if a_hi > a_lo:
                    u_mid = 0.5 * (a_lo + a_hi)
                    head += f" (wall {i} there: {w_obs.alpha + w_obs.beta * u_mid:.2f} px)"
            if p is None:
                print(head + ", not paired")
                continue
            model = p.make(true)
            res = model.residual(p.z, model.predict(true, city.world.offsets[p.building]))
            w = loc.rough_map.walls[p.feature_id]
            print(
                head + f", paired with wall {p.feature_id} of building {p.building} (direction "
                f"{np.rad2deg(w.theta_b_rad):.0f} deg): residual at the truth {np.rad2deg(res[0]):+.1f} deg, "
                f"NIS {nis_at(p, true, city.world.offsets[p.building]):.1f}"
            )
        vp_pairs = sum(p is not None for p in a.vanishing_points)
        corner_pairs = sum(p is not None for p in a.corners)
        print(f"  vps paired {vp_pairs}/{len(vps)}, corners paired {corner_pairs}/{len(f.corners)}")
        for i, (what, nis) in enumerate(labels):
            p, obs = a.walls[i], f.walls[i]
            where = f"columns {obs.u_min:.0f}..{obs.u_max:.0f}"
            if p is not None:
                w = loc.rough_map.walls[p.feature_id]
                deg = np.rad2deg(w.theta_b_rad)
                where += f", map wall {p.feature_id} of building {p.building} ({deg:.0f} deg)"
            print(f"  wall {i}: {what}, {where}" + ("" if np.isnan(nis) else f", NIS at truth {nis:.1f}"))
            if not np.isnan(nis):
                every_nis.append(nis)
        if not inside:
            wrong = [w for w, _ in labels if "other" in w]
            outside["a wrong pairing" if wrong else "right pairings only"] += 1
    for key, n in outside.items():
        print(f"outside the ellipse with {key}: {n}")
    if every_nis:
        q = np.percentile(every_nis, [50, 90])
        print(f"pairing NIS at the truth: median {q[0]:.2f}, p90 {q[1]:.2f}, n {len(every_nis)}")


if __name__ == "__main__":
    main()
