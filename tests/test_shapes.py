"""Road users shaped like road users, mixed pixels and dark surfaces: the geometry against closed forms,
the sensor model's properties, and the detector's defences (mixed-pixel filter, recurring-range
background)."""

from __future__ import annotations

import numpy as np
import pytest

from services.detector.background import BackgroundSettings, RangeImageBackground
from services.detector.mixed import MixedPixelSettings, between_surfaces, isolated
from simulator.lidar import SimulatedLidar
from simulator.motion import trial
from simulator.raycast import _ray_capsule, _ray_disc_cylinder
from simulator.scene import Scene
from simulator.shapes import (
    BOX,
    STRIDE_PER_LEG,
    UNUSED,
    draw_body,
    envelope,
    envelope_bounds,
    part_bounds,
    swing_rad,
)

FAR = 1e9


def _scene(agents=(), static=(), shapes="articulated", **sensor) -> Scene:
    spec = {"position_m": [0.0, 0.0, 1.5], "range_noise_m": 0.0, **sensor}
    return Scene.model_validate(
        {"name": "t", "sensors": [spec], "agents": list(agents), "static": list(static), "shapes": shapes}
    )


# ---- the primitives against closed forms ------------------------------------------------------------


def test_a_ray_meets_a_sphere_a_capsule_side_and_its_end_where_geometry_says() -> None:
    # sphere (a = b) of radius 0.5 at x = 10: entered at 9.5
    assert _ray_capsule(0, 0, 0, 1, 0, 0, 10, 0, 0, 10, 0, 0, 0.5, FAR) == pytest.approx(9.5)
    # a vertical capsule z 0..2 at x = 5, radius 0.2: from the side at z = 1, entered at 4.8
    assert _ray_capsule(0, 0, 1, 1, 0, 0, 5, 0, 0, 5, 0, 2, 0.2, FAR) == pytest.approx(4.8)
    # from straight above: its upper end's cap, top at z = 2.2
    assert _ray_capsule(5, 0, 10, 0, 0, -1, 5, 0, 0, 5, 0, 2, 0.2, FAR) == pytest.approx(7.8)
    # a ray passing 0.25 beside it misses; one already blocked nearer keeps its distance
    assert _ray_capsule(0, 0.25, 1, 1, 0, 0, 5, 0, 0, 5, 0, 2, 0.2, FAR) == FAR
    assert _ray_capsule(0, 0, 1, 1, 0, 0, 5, 0, 0, 5, 0, 2, 0.2, 3.0) == 3.0
    # slantwise: a 45° ray into a horizontal capsule along y at z = 0, radius 0.3, from (-5, 0, 5)
    d = np.array([1.0, 0.0, -1.0]) / np.sqrt(2)
    t = _ray_capsule(-5, 0, 5, *d, 0, -1, 0, 0, 1, 0, 0.3, FAR)
    assert t == pytest.approx(np.hypot(5, 5) - 0.3)


def test_a_ray_meets_a_wheel_on_its_tread_and_on_its_face() -> None:
    # a wheel: axis along y from -0.02 to 0.02, centre (5, 0, 0.34), radius 0.34
    wheel = (5, -0.02, 0.34, 5, 0.02, 0.34, 0.34)
    assert _ray_disc_cylinder(0, 0, 0.34, 1, 0, 0, *wheel, FAR) == pytest.approx(5 - 0.34)  # the tread
    assert _ray_disc_cylinder(5.1, -4, 0.4, 0, 1, 0, *wheel, FAR) == pytest.approx(4 - 0.02)  # the face
    assert _ray_disc_cylinder(5.5, -4, 0.34, 0, 1, 0, *wheel, FAR) == FAR  # beside the rim
    assert _ray_disc_cylinder(0, 0, 0.75, 1, 0, 0, *wheel, FAR) == FAR  # above it
    # slantwise onto the face: 30° off the axis, aimed at the hub
    d = np.array([np.sin(np.pi / 6), np.cos(np.pi / 6), 0.0])
    o = np.array([5, 0, 0.34]) - 4 * d
    assert _ray_disc_cylinder(*o, *d, *wheel, FAR) == pytest.approx(4 - 0.02 / np.cos(np.pi / 6))


# ---- the shapes ----------------------------------------------------------------------------------------


def test_a_walkers_legs_swing_by_the_gait_angle_and_against_each_other_and_the_arms() -> None:
    body = draw_body("pedestrian", (0.5, 0.5, 1.75), None, np.random.default_rng(3))
    stride = STRIDE_PER_LEG * 0.53 * body.height_m
    for speed in (0.5, 1.4):
        parts = body.parts(stride / 4, speed)  # a quarter stride: the first leg furthest forward
        legs, arms = parts[[0, 3]], parts[[1, 4]]

        def forward_angle(rows: np.ndarray) -> np.ndarray:
            return np.arctan2(rows[:, 4] - rows[:, 1], rows[:, 3] - rows[:, 6])  # from hanging straight

        np.testing.assert_allclose(forward_angle(legs), [swing_rad(speed), -swing_rad(speed)], atol=1e-9)
        np.testing.assert_allclose(forward_angle(arms), [-0.7 * swing_rad(speed), 0.7 * swing_rad(speed)])
    standing = body.parts(stride / 4, 0.0)
    assert np.allclose(standing[[0, 3], 1], standing[[0, 3], 4])  # still: the legs hang straight
    assert swing_rad(1.4) == pytest.approx(0.40) and swing_rad(5.0) == pytest.approx(0.55)


@pytest.mark.parametrize("kind", ["pedestrian", "cyclist", "scooter", "car"])
def test_the_agents_box_is_the_tight_box_of_its_shape_over_the_gait(kind: str) -> None:
    nominal = {"pedestrian": (0.5, 0.5, 1.75), "cyclist": (1.8, 0.6, 1.7), "scooter": (1.1, 0.6, 1.8),
               "car": (4.5, 1.8, 1.5)}[kind]  # fmt: skip
    rng = np.random.default_rng(11)
    for _ in range(5):
        body = draw_body(kind, nominal, None, rng)
        length, width, height = envelope(body)
        low, high = envelope_bounds(body)
        np.testing.assert_allclose((low + high)[:2], 0.0, atol=1e-9)  # centred on the agent's box
        assert low[2] >= -1e-9 and high[2] == pytest.approx(height)  # standing on the ground
        drawn = (width, height) if kind == "pedestrian" else (length, width, height)  # a stride is no box
        assert all(abs(a - b) / b < 0.15 for a, b in zip(drawn, nominal[-len(drawn) :], strict=True))
        for travelled in np.linspace(0.0, 3.0, 17):
            lo, hi = part_bounds(body.parts(float(travelled), {"pedestrian": 1.4}.get(kind, 5.0)))
            assert np.all(lo >= low - 1e-6) and np.all(hi <= high + 1e-6)


def test_part_bounds_are_exact_for_each_primitive() -> None:
    rows = np.full((4, 9), 0.0)
    rows[:, 0] = UNUSED
    rows[0] = (0.0, 0, 0, 0, 1, 0, 0, 0.2, 10)  # capsule along x
    rows[1] = (1.0, 3, -0.1, 1, 3, 0.1, 1, 0.5, 10)  # wheel along y: reaches 0.5 in x and z, 0.1 in y
    rows[2] = (BOX, -2, 0, 0.5, 0.3, 0.4, 0.5, 0, 10)
    lo, hi = part_bounds(rows)
    np.testing.assert_allclose(lo, [-2.3, -0.4, -0.2])
    np.testing.assert_allclose(hi, [3.5, 0.4, 1.5])


def _agent_points(shapes: str, kind: str = "pedestrian", **sensor):
    agent = {"id": "a", "kind": kind, "path_m": [[8.0, -4.0], [8.0, 4.0]], "speed_mps": {"mean": 1.4}}
    scene = _scene([agent], shapes=shapes, **sensor)
    motions = trial(scene, 1)
    lidar = SimulatedLidar(scene, scene.sensors[0], motions, 1)
    chunk = lidar.packets(2.0, 75)  # one revolution, the agent crossing in front at x = 8
    return chunk.points_site[chunk.hit == 0], motions[0], scene


def test_a_walker_returns_from_inside_its_box_and_less_than_the_box_would() -> None:
    shaped, motion, scene = _agent_points("articulated")
    boxed, _, _ = _agent_points("boxes")
    centre, _, yaw = motion.state(np.array([2.05]), scene.ground)
    length, width, height = motion.agent.size
    c, s = np.cos(yaw[0]), np.sin(yaw[0])
    local = (shaped - centre[0]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # along, across, up
    assert len(shaped) > 20
    assert np.all(np.abs(local[:, 0]) <= length / 2 + 0.12)  # it walks 0.14 m during the revolution
    assert np.all(np.abs(local[:, 1]) <= width / 2 + 0.12) and np.all(
        np.abs(local[:, 2]) <= height / 2 + 1e-6
    )
    assert len(shaped) < 0.9 * len(boxed)  # a body is not a 0.5 m box: beams pass between the legs


def test_a_cars_windows_return_nothing_and_its_body_does() -> None:
    points, motion, scene = _agent_points("articulated", kind="car")
    body = motion.body
    assert body is not None
    belt, roof = 0.62 * body.height_m, 0.95 * body.height_m
    z = points[:, 2] - scene.ground.height(points[:, 0], points[:, 1])
    assert np.sum(z < belt) > 30
    assert not np.any((z > belt + 0.02) & (z < roof - 0.02))  # the glass band


def test_a_mixed_pixel_lies_between_its_two_surfaces_at_the_share_the_scene_sets() -> None:
    pole = {"kind": "pole", "position_m": [6.0, 0.0], "radius_m": 0.3, "height_m": 6.0}
    wall = {"center_m": [20.5, 0.0, 0.0], "size_m": [1.0, 60.0, 40.0]}
    counts = {}
    for share in (0.0, 0.5, 1.0):
        scene = _scene(static=[pole, wall], mixed_pixel_share=share)
        chunk = SimulatedLidar(scene, scene.sensors[0], [], 1).packets(0.0, 150)
        xy = chunk.points_site[..., :2][chunk.hit <= -3]  # the wall (-3) and the pole (-4), not the ground
        xy = xy[np.abs(np.arctan2(xy[:, 1], xy[:, 0])) < np.deg2rad(10)]  # the pole and the wall behind it
        r = np.hypot(*xy.T)
        near, far = 6.0 - 0.3, 20.0 / np.abs(np.cos(np.arctan2(xy[:, 1], xy[:, 0])))
        at_pole = np.abs(np.hypot(xy[:, 0] - 6.0, xy[:, 1]) - 0.3) < 0.01
        at_wall = np.abs(xy[:, 0] - 20.0) < 0.01
        mixed = ~at_pole & ~at_wall
        assert np.all(r[mixed] > near - 0.01) and np.all(r[mixed] < far[mixed] + 0.01)
        counts[share] = int(mixed.sum())
    assert counts[0.0] == 0 and 0 < counts[0.5] < counts[1.0]
    # both pole edges on the rings that see the pole and the wall behind it: up to 2 x 16 x 2 turns
    assert counts[1.0] >= 25


def test_dark_surfaces_are_lost_at_range_before_bright_ones() -> None:
    walls = [
        {"center_m": [45.5, -6.0, 0.0], "size_m": [1.0, 10.0, 40.0], "surface": "glass"},
        {"center_m": [45.5, 6.0, 0.0], "size_m": [1.0, 10.0, 40.0], "surface": "metal"},
    ]
    scene = _scene(static=walls)
    chunk = SimulatedLidar(scene, scene.sensors[0], [], 1).packets(0.0, 150)
    dark, bright = int(np.sum(chunk.hit == -3)), int(np.sum(chunk.hit == -4))
    assert bright > 100 and dark < 0.5 * bright
    near = _scene(static=[{**w, "center_m": [15.5, w["center_m"][1], 0.0]} for w in walls])
    chunk = SimulatedLidar(near, near.sensors[0], [], 1).packets(0.0, 150)
    assert np.sum(chunk.hit == -3) == pytest.approx(np.sum(chunk.hit == -4), rel=0.05)  # near: both return


# ---- the detector's defences ----------------------------------------------------------------------------


def _image(cells: np.ndarray, ranges: np.ndarray, bins: int = 1800) -> np.ndarray:
    image = np.full(16 * bins, np.inf, np.float32)
    image[cells] = ranges
    return image


def test_a_lone_return_far_from_every_surface_around_it_is_a_mixed_pixel() -> None:
    bins, s = 1800, MixedPixelSettings()
    # an object at 10 m on ring 5 (bins 100-107) and ring 6; a wall at 30 m on ring 5 beyond bin 110
    ring = np.array([5] * 8 + [5] + [6, 6] + [5] * 5)
    az = np.array([*range(100, 108), 109, 100, 101, *range(111, 116)])
    rng = np.array([10.0] * 8 + [17.0] + [10.0, 10.1] + [30.0] * 5)  # bin 109: between the two, alone
    cell = ring * bins + az
    image = _image(cell, rng)
    lone = isolated(cell, rng, image, 16, bins, s)
    assert lone.tolist() == [False] * 8 + [True] + [False] * 7
    assert not isolated(cell, rng, image, 16, bins, MixedPixelSettings(enabled=False)).any()
    # a thin pole far away: one return per ring, but the ring above sees it at the same range
    pole_cells, pole_ranges = np.array([3 * bins + 40, 4 * bins + 40]), np.array([40.0, 40.05])
    assert not isolated(pole_cells, pole_ranges, _image(pole_cells, pole_ranges), 16, bins, s).any()


def test_a_return_between_two_flat_surfaces_is_a_mixed_pixel_and_a_slanted_surface_is_not() -> None:
    bins, s = 1800, MixedPixelSettings()
    # ring 5: a surface at 10 m (bins 100-104), one return at 13 m (105), a wall at 20 m (106-110)
    az = np.arange(100, 111)
    edge = np.array([10.0] * 5 + [13.0] + [20.0] * 5)
    cell = 5 * bins + az
    assert (
        between_surfaces(cell, edge, _image(cell, edge), bins, s).tolist()
        == [False] * 5 + [True] + [False] * 5
    )
    # a car's side seen slantwise: every return 0.6 m beyond the one before, between its neighbours
    slanted = 10.0 + 0.6 * np.arange(11)
    assert not between_surfaces(cell, slanted, _image(cell, slanted), bins, s).any()


def test_the_background_is_the_range_a_cell_reads_again_and_again_not_a_passing_or_mixed_one() -> None:
    model = RangeImageBackground(1, BackgroundSettings(azimuth_bin_deg=72.0, learn_s=2.9))
    rng = np.random.default_rng(0)
    # cell 0: a pole at 13 m whose beam comes back mixed (13..40 m) one time in three;
    # cell 1: a wall at 30 m that a walker crosses in front of now and then;
    # cell 2: empty but for a mixed pixel once; cell 3: a far surface that returns one time in ten
    for k in range(30):
        cells, ranges = [0, 1], [13.0 if rng.random() > 0.33 else rng.uniform(13.5, 40.0), 30.0]
        if k % 4 == 0:
            ranges[1] = rng.uniform(5.0, 20.0)
        if k == 7:
            cells.append(2), ranges.append(22.0)
        if k % 10 == 3:
            cells.append(3), ranges.append(80.0)
        if 20 <= k < 27:  # cell 4 (no static surface): a car's side passing at 32 m for 0.7 s
            cells.append(4), ranges.append(32.0 + 0.1 * (k % 2))
        elif 10 <= k < 20:  # ... after its front came towards the sensor from 43 m
            cells.append(4), ranges.append(43.0 - 0.7 * (k - 10))
        az = np.array(cells) * 72.0 + 1.0
        model.update(np.zeros(len(cells), np.int64), az, np.array(ranges), k * 0.1)
    assert model.learned
    learned = model.range_m.reshape(-1)
    assert learned[0] == pytest.approx(13.0, abs=0.01)  # the pole, not its mixed pixels
    assert learned[1] == pytest.approx(30.0, abs=0.01)
    assert learned[2] == pytest.approx(22.0) and learned[3] == pytest.approx(80.0)  # read too seldom: kept
    assert learned[4] == pytest.approx(43.0)  # read for a while only: not a surface; the farthest it read


def test_a_static_edge_cell_reading_both_of_its_surfaces_takes_neither_for_an_object() -> None:
    """A cell on a parked car's corner reads the car (9 m) one turn and the road behind it (15 m) the
    next, as the rotor's phase moves, all through the learning and after: both are its background; a
    walker in front of it (6 m) is not."""
    model = RangeImageBackground(1, BackgroundSettings(azimuth_bin_deg=72.0, learn_s=2.9, neighbour_bins=0))
    rng = np.random.default_rng(3)
    for k in range(30):
        model.update(
            np.zeros(1, np.int64), np.array([1.0]), np.array([9.0 if rng.random() < 0.5 else 15.0]), k * 0.1
        )
    assert model.learned and model.range_m[0, 0] == pytest.approx(15.0, abs=0.01)
    after = model.update(np.zeros(3, np.int64), np.full(3, 1.0), np.array([9.0, 15.0, 6.0]), 3.1)
    assert after.tolist() == [False, False, True]
    assert model.near_m[0, 0] == pytest.approx(9.0, abs=0.01)


def test_a_low_face_no_longer_than_a_car_is_wide_is_its_front_and_the_car_grows_behind_it() -> None:
    from services.detector.boxes import fit_box

    rng = np.random.default_rng(5)
    # a car's front at 25 m along +x, its bumper and grille (its windows gave nothing): 1.8 m across and
    # 0.75 m high. (Up to its belt line, 0.9 m, it is as much a cyclist seen in part: its track decides.)
    face = np.column_stack(
        [25.0 + rng.normal(0, 0.02, 30), np.linspace(-0.9, 0.9, 30), rng.uniform(0.3, 0.75, 30)]
    )
    box = fit_box(face, 0.0, np.zeros(2))
    assert box.object_class == "car"
    assert abs(np.cos(box.yaw)) == pytest.approx(1.0, abs=0.02)  # its length along the line of sight
    assert box.center[0] == pytest.approx(25.0 + 4.5 / 2, abs=0.1) and box.size[:2] == pytest.approx(
        (4.5, 1.8), abs=0.05
    )


def test_an_agent_is_visible_by_its_returns_above_the_ground_not_its_feet() -> None:
    from simulator.lidar import visible_hits

    # at 9 m the -9° laser of a sensor 1.5 m up meets the walker 7 cm above the road: its feet
    agent = {"id": "a", "kind": "pedestrian", "path_m": [[9.0, -4.0], [9.0, 4.0]], "speed_mps": {"mean": 1.4}}
    scene = _scene([agent])
    lidar = SimulatedLidar(scene, scene.sensors[0], trial(scene, 1), 1)
    chunk = lidar.packets(2.0, 75)
    seen = visible_hits(chunk, scene.ground)
    returned = chunk.hit.reshape(-1) == 0
    low = chunk.points_site.reshape(-1, 3)[:, 2] < 0.2
    assert np.sum(returned & low) > 0  # its feet return
    assert np.array_equal(seen == 0, returned & ~low)


def test_the_evaluations_take_shapes_and_mixed_pixels_and_refuse_a_share_out_of_range(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from arcas.eval_detection import main

    assert main(["--mixed-pixels", "1.5", "--seeds", "1"]) == 2
    assert "--mixed-pixels must be a share from 0 to 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--shapes", "blobs"])


def test_an_upright_object_on_a_track_faster_than_anyone_walks_is_a_rider() -> None:
    from services.detector.priors import RIDER_SPEED_MPS, Priors, riding

    def priors(speed: float, car: bool = False) -> Priors:
        return Priors(np.array([[5.0, 0.0]]), np.zeros(1), np.array([[0.6, 0.5]]), np.array([car]),
                      np.array([[speed, 0.0]]))  # fmt: skip

    on_it = np.array([[0.0], [0.1]])  # two points: inside the footprint and 0.1 m from it
    assert riding(on_it, priors(RIDER_SPEED_MPS + 0.5))
    assert not riding(on_it, priors(1.4))  # a walker
    assert not riding(on_it, priors(8.0, car=True))  # a car's track is not a rider's
    assert not riding(np.array([[1.0]]), priors(4.0))  # beside the track, not on it
    # a walker beside a scooter, both tracked: its points are on its own (slow) track, nearer on average
    two = Priors(np.array([[5.0, 0.0], [5.0, 0.8]]), np.zeros(2), np.array([[0.6, 0.5], [0.5, 0.5]]),
                 np.array([False, False]), np.array([[4.0, 0.0], [1.2, 0.0]]))  # fmt: skip
    assert not riding(np.array([[0.2, 0.0], [0.5, 0.0]]), two)
    assert riding(np.array([[0.0, 0.3], [0.0, 0.6]]), two)


@pytest.mark.parametrize("bearing_deg", [0.0, 55.0, 130.0, 200.0, 290.0])
def test_a_walker_is_placed_on_its_axis_though_only_its_near_half_returns(bearing_deg: float) -> None:
    from services.detector.boxes import fit_box

    # a round trunk (radius 0.115 m, 1.0-1.6 m up) 12 m away, cut by beams 0.2° apart as a VLP-16's are;
    # its legs, below half its height, swing 0.3 m ahead: the centre is the trunk's axis, not the
    # middle of what returned (which lies in front of the axis and ahead with the legs)
    radius, bearing = 0.115, np.radians(bearing_deg)
    axis = 12.0 * np.array([np.cos(bearing), np.sin(bearing)])
    heading = np.array([-np.sin(bearing), np.cos(bearing)])  # walking across the beam
    points = []
    for azimuth in np.radians(np.arange(-2.0, 2.0, 0.2)) + bearing:
        beam = np.array([np.cos(azimuth), np.sin(azimuth)])
        along = beam @ axis
        miss = np.linalg.norm(axis - along * beam)
        if miss < radius:
            hit = beam * (along - np.sqrt(radius**2 - miss**2))
            points += [[*hit, z] for z in np.linspace(1.0, 1.6, 5)]
    legs = [[*(axis + heading * 0.3 + 0.05 * k * heading), z] for k in range(3) for z in (0.2, 0.45, 0.7)]
    box = fit_box(np.array(points + legs), 0.0, np.zeros(2))
    assert box.object_class == "pedestrian"
    assert np.linalg.norm(box.center[:2] - axis) <= 0.015, box.center[:2] - axis


def test_a_known_car_seen_at_its_corner_gives_its_own_heading_and_a_roof_alone_does_not() -> None:
    from services.detector.boxes import ExpectedCar, fit_box

    rng = np.random.default_rng(3)
    # a windowless car at its corner, 20 m out, turned 25° from where its track last pointed: a low L,
    # its side 3 m and its front 1.5 m seen (the rest hidden), sill to belt line
    heading = np.radians(25.0)
    axis, across = np.array([np.cos(heading), np.sin(heading)]), np.array([-np.sin(heading), np.cos(heading)])
    corner = np.array([20.0, 0.0])
    side = corner + np.outer(np.linspace(0.0, 3.0, 40), axis)
    front = corner + np.outer(np.linspace(0.0, 1.5, 20), across)
    xy = np.vstack([side, front]) + rng.normal(0, 0.02, (60, 2))
    low_l = np.column_stack([xy, rng.uniform(0.3, 0.9, 60)])
    track = ExpectedCar(yaw=0.0, length=4.5, width=1.8, center_xy=corner + 2.25 * axis + 0.9 * across)
    box = fit_box(low_l, 0.0, np.zeros(2), track)
    assert box.yaw_measured and np.degrees(abs(box.yaw - heading)) < 2.0
    # a roof: a filled patch with no faces, its axes are not worth the track's
    roof = corner + rng.uniform(0, 1.2, (60, 1)) * axis + rng.uniform(0, 1.0, (60, 1)) * across
    box = fit_box(np.column_stack([roof, np.full(60, 1.45)]), 0.0, np.zeros(2), track)
    assert not box.yaw_measured and box.yaw == pytest.approx(0.0)


def test_a_known_car_going_away_is_placed_from_its_rear_face_not_from_its_lagging_track() -> None:
    """A car driving away 25 m out shows its rear (bumper to belt line across its width); its track's
    prediction lags 0.6 m. The rear is where the car ends: the box goes from it, its centre half the
    track's length beyond (before, any centre the points allowed was taken, the prediction's among them,
    and the lag stayed). A roof strip, no face, still leaves the centre to the prediction."""
    from services.detector.boxes import ExpectedCar, fit_box

    rng = np.random.default_rng(5)
    heading = np.radians(10.0)
    axis, across = np.array([np.cos(heading), np.sin(heading)]), np.array([-np.sin(heading), np.cos(heading)])
    centre = 25.0 * axis  # the sensor at the origin, behind the car
    rear = centre - 2.25 * axis
    xy = rear + np.outer(rng.uniform(-0.9, 0.9, 50), across) + rng.normal(0, 0.02, (50, 2))
    face = np.column_stack([xy, rng.uniform(0.3, 0.9, 50)])
    lagging = ExpectedCar(yaw=heading, length=4.5, width=1.8, center_xy=centre - 0.6 * axis)
    box = fit_box(face, 0.0, np.zeros(2), lagging)
    assert np.linalg.norm(box.center[:2] - centre) <= 0.05, box.center[:2] - centre
    # the roof, 1.5 m of it seen above something in front, its near end not the car's end
    roof_xy = (
        centre + np.outer(rng.uniform(-0.8, 0.7, 50), axis) + np.outer(rng.uniform(-0.8, 0.8, 50), across)
    )
    roof = np.column_stack([roof_xy, np.full(50, 1.45)])
    box = fit_box(roof, 0.0, np.zeros(2), lagging)
    assert np.linalg.norm(box.center[:2] - lagging.center_xy) <= 0.05
