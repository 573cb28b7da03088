"""The junction tasks of the attention benchmark: floor plans, cues, lighting, floor patches, experts."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.sim.attention_episodes import STOP, expert_action, record_episodes
from visnav.sim.attention_worlds import (
    TASKS,
    CorridorLighting,
    TaskSpec,
    blotched_poster,
    door_texture,
    sample_variant,
    striped_poster,
    task_spec,
    tiles_texture,
    walls_from_rectangles,
)
from visnav.sim.camera import CameraRenderer, FloorPatch
from visnav.sim.world import World


def _total_length(walls):
    return float(np.sum(np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1])))


def test_walls_of_a_floor_plan():
    # one square: its four sides
    one = walls_from_rectangles([(0, 0, 2, 2)])
    assert len(one) == 4 and _total_length(one) == pytest.approx(8.0)
    # two squares side by side: the shared edge is a doorway, the outline is 2 x 4 + 2 x 2 = 12 m
    two = walls_from_rectangles([(0, 0, 2, 2), (2, 0, 4, 2)])
    assert _total_length(two) == pytest.approx(12.0)
    assert not np.any((np.abs(two[:, 0] - 2) < 1e-9) & (np.abs(two[:, 2] - 2) < 1e-9))
    # a T: corridor (0..3, -1..1) into a junction square (3..5, -1..1) with arms up and down to |y| = 4
    tee = walls_from_rectangles([(0, -1, 3, 1), (3, -1, 5, 1), (3, 1, 5, 4), (3, -4, 5, -1)])
    # closed end 2 + corridor sides 2 x 3 + far wall 8 + arm inner sides 2 x 3 + arm ends 2 x 2
    assert _total_length(tee) == pytest.approx(2 + 6 + 8 + 6 + 4)
    with pytest.raises(ConfigError, match="x1 > x0"):
        walls_from_rectangles([(0, 0, 0, 1)])


def test_cue_textures_share_the_mean_grey_and_differ_in_what_they_should():
    rng = np.random.default_rng(0)
    stripes, blotches = striped_poster(rng).astype(float), blotched_poster(rng).astype(float)
    # same mean grey (an intensity filter cannot tell them apart) ...
    assert abs(stripes.mean() - blotches.mean()) < 6.0
    # ... but the stripes have far more horizontal gradient (a texture filter can)
    assert np.abs(np.diff(stripes, axis=1)).mean() > 4 * np.abs(np.diff(blotches, axis=1)).mean()
    dark, light = door_texture(rng, True).astype(float), door_texture(rng, False).astype(float)
    # equal and opposite contrast to the wall grey: the same edge strength for either door
    assert 170 - dark.mean() == pytest.approx(light.mean() - 170, abs=1.0)
    tiles = tiles_texture(rng, (2.0, 1.5)).astype(float)
    assert tiles.mean() == pytest.approx(105.0, abs=2.0) and tiles.std() > 30


@pytest.mark.parametrize("name", list(TASKS))
def test_variants_route_through_the_cued_branches(name):
    spec = TASKS[name]
    for choices in (("left",) * len(spec.junction_cues), ("right",) * len(spec.junction_cues)):
        v = sample_variant(spec, np.random.default_rng(3), choices=choices)
        assert v.choices == choices
        task = v.task
        # the first turn goes to +y for "left" (heading +x), -y for "right"
        second = task.route_xy[2]
        assert np.sign(second[1]) == (1.0 if choices[0] == "left" else -1.0)
        # the route stays in free space
        pts = np.vstack(
            [np.linspace(a, b, 20) for a, b in zip(task.route_xy[:-1], task.route_xy[1:], strict=True)]
        )
        assert np.all(task.world.is_free(pts, 0.3))
        # the poster / door target is on the chosen side of the robot arriving at J1
        if spec.junction_cues[0] in ("poster", "door"):
            target = next(o for o in task.world.visual_objects if o.name in ("striped-poster", "dark-door"))
            assert np.sign(target.centre_xy[1]) == (1.0 if choices[0] == "left" else -1.0)
        if spec.stop == "tiles":
            assert len(v.floor_patches) == 1 and v.tiles_start_m is not None
    with pytest.raises(ConfigError, match="choices"):
        sample_variant(spec, np.random.default_rng(0), choices=("up",) * len(spec.junction_cues))


def test_task_specs_and_names():
    assert set(TASKS) == {"poster-door", "door-tiles", "light-poster"}
    # every task needs two cues of different kinds: one read from intensity, one from texture
    kinds = {"poster": "texture", "tiles": "texture", "door": "intensity", "light": "intensity"}
    for spec in TASKS.values():
        cues = list(spec.junction_cues) + (["tiles"] if spec.stop == "tiles" else [])
        assert len(cues) == 2 and {kinds[c] for c in cues} == {"texture", "intensity"}
    with pytest.raises(ConfigError, match="--task"):
        task_spec("fly")
    with pytest.raises(ConfigError, match="junction_cues"):
        TaskSpec(name="x", junction_cues=("smell",), stop="end", description="")


def test_lighting_ramps_to_the_lit_side():
    light = CorridorLighting(
        level=1.0,
        amplitude=0.0,
        wavevector=(1.0, 0.0),
        phase=0.0,
        light_junction=((4.0, 0.0), (1.0, 0.0), 1),
        dim=0.4,
    )
    pts = np.array([[1.0, 0.0, 1.0], [4.5, 0.9, 1.0], [4.5, -0.9, 1.0], [4.0, 3.0, 0.0], [4.0, -3.0, 0.0]])
    g = light(pts)
    assert g[0] == pytest.approx(1.0)  # the main corridor is not affected
    assert g[1] > 0.9 > 0.5 > g[2]  # the far wall: bright on the lit (left) side
    assert g[3] == pytest.approx(1.0) and g[4] == pytest.approx(0.4)


def test_floor_patch_and_illumination_in_the_renderer():
    world = World.box(6.0, 4.0)
    pose = [0.5, 2.0, 0.0]
    plain = CameraRenderer(world, noise_sigma=0.0)
    # defaults: render is the image of render_with_truth, as before
    rng = np.random.default_rng(0)
    assert np.array_equal(plain.render(pose, rng), plain.render_with_truth(pose, rng)[0])
    tex = tiles_texture(np.random.default_rng(1), (2.0, 2.0))
    patched = CameraRenderer(
        world,
        noise_sigma=0.0,
        floor_patches=[FloorPatch(x_range_m=(3.0, 5.0), y_range_m=(1.0, 3.0), texture=tex)],
    )
    a, b = plain.render(pose, rng).astype(float), patched.render(pose, rng).astype(float)
    assert np.array_equal(a[:120], b[:120])  # above the horizon nothing changes
    assert b[175:205, 100:220].std() > 3 * a[175:205, 100:220].std()  # the tiles, 2.5 to 4.5 m ahead
    half = CameraRenderer(world, noise_sigma=0.0, illumination=lambda p: np.full(len(p), 0.5))
    c = half.render(pose, rng).astype(float)
    assert np.allclose(c, np.round(0.5 * a), atol=1.0)
    with pytest.raises(ConfigError, match="illumination"):
        CameraRenderer(world, illumination=3.0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="min < max"):
        FloorPatch(x_range_m=(1.0, 0.0), y_range_m=(0.0, 1.0), texture=tex)


@pytest.mark.parametrize("name", list(TASKS))
def test_the_expert_reaches_the_goal(name):
    v = sample_variant(TASKS[name], np.random.default_rng(11))
    eps = record_episodes(v.task, v.renderer(noise_sigma=0.0), 1, np.random.default_rng(2), perturb_prob=0.0)
    assert len(eps) == 1 and eps[0].actions[-1] == STOP
    assert np.linalg.norm(eps[0].poses[-1, :2] - v.task.goal_xy) < v.task.stop_radius_m
    assert expert_action(v.task, [*v.task.route_xy[0], 0.0]) == 0


def test_policy_episodes_label_the_visited_states_with_the_expert():
    from visnav.sim.attention_episodes import FORWARD
    from visnav.sim.attention_worlds import record_policy_episodes

    resets = []
    rng = np.random.default_rng(5)
    eps = record_policy_episodes(
        TASKS["door-tiles"], lambda image: FORWARD, 2, rng, reset=lambda: resets.append(1)
    )
    assert len(eps) == 2 and len(resets) == 2
    for ep in eps:
        assert not ep.success  # straight ahead hits the junction's far wall
        assert ep.images.shape[0] == len(ep.actions) == len(ep.poses) > 1
        assert ep.images.dtype == np.uint8
        # the labels are what the expert would do where the policy took the robot; it would have turned
        assert set(ep.actions.tolist()) - {FORWARD}
    with pytest.raises(ConfigError, match="n_episodes"):
        record_policy_episodes(TASKS["door-tiles"], lambda image: FORWARD, 0, np.random.default_rng(5))
