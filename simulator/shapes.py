"""Road users shaped like road users: a walking body, a rider on a bicycle or a scooter, a car.

Each shape is a handful of primitives in the agent's own frame (x forward along its heading, y left,
z up, the origin on the ground under the centre of its box), posed by its gait: a pedestrian's legs
swing with a stride that scales with the body, its arms swing against the legs, a cyclist's legs
follow the pedals. One primitive per row of a ``(P, PART_COLUMNS)`` array:

- ``CAPSULE``: a segment a–b swept by a sphere of radius r (limbs, torso, head, frame tubes);
- ``CYLINDER``: a segment a–b swept by a disc of radius r, flat ends (wheels);
- ``BOX``: axis-aligned, centre a, half sizes b (car body, scooter deck).

The last column is the surface's reflectivity (0–255 as a VLP-16 reports it); 0 means the beam ends
there without a return (a car's windows). Bodies are drawn per agent (height, build, clothing, paint)
around the scene's nominal size; the agent's box becomes the tight box of its shape over the whole
gait, as a labeller draws one box per road user.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np

Shapes = Literal["articulated", "boxes"]
SHAPES: tuple[Shapes, ...] = ("articulated", "boxes")

CAPSULE, CYLINDER, BOX, UNUSED = 0.0, 1.0, 2.0, -1.0
PART_COLUMNS = 9  # kind, ax, ay, az, bx, by, bz, r, reflectivity
MAX_PARTS = 20

SKIN = 30.0
TYRE = 5.0
WINDOW = 0.0  # no return: the beam passes into the glass and nothing comes back
# Walking: the legs swing ±0.40 rad at 1.4 m/s (a 0.7 m step for a 0.9 m leg), less when slower.
SWING_RAD_AT_WALK = 0.40
WALK_MPS = 1.4
MAX_SWING_RAD = 0.55
STRIDE_PER_LEG = 1.55  # one stride (two steps) ≈ 1.55 leg lengths
CRANK_DEVELOPMENT_M = 4.3  # distance ridden per turn of the pedals


@dataclass(frozen=True)
class Body:
    """One road user's drawn build: which shape, its scale, and its surfaces."""

    kind: str
    height_m: float  # pedestrian / rider standing height, or the car's height
    width_m: float  # shoulder width, or the car's width
    length_m: float  # the vehicle's length (pedestrian: unused)
    reflectivity: float  # clothing or paint
    offset: tuple[float, float]  # shift (x, y) that centres the shape's tight box on the origin

    def parts(self, travelled_m: float, speed_mps: float) -> np.ndarray:
        """(P, PART_COLUMNS) primitives posed ``travelled_m`` along the way, moving at ``speed_mps``."""
        parts = _POSE[self.kind](self, travelled_m, speed_mps)
        used = parts[:, 0] != UNUSED
        parts[used, 1:3] += self.offset
        ends = used & (parts[:, 0] != BOX)  # a box holds its centre in a and its half sizes in b
        parts[ends, 4:6] += self.offset
        return parts


def draw_body(
    kind: str,
    nominal_size_m: tuple[float, float, float],
    reflectivity: float | None,
    rng: np.random.Generator,
) -> Body:
    """A build drawn around the scene's nominal size (length, width, height) for an agent of ``kind``;
    its clothing or paint drawn from dark to light unless the scene gives the surface."""
    length, width, height = nominal_size_m
    scale = float(np.clip(rng.normal(1.0, 0.05), 0.88, 1.12))
    build = float(np.clip(rng.normal(1.0, 0.08), 0.85, 1.2))
    if kind == "car":
        paint = float(np.exp(rng.uniform(np.log(8.0), np.log(90.0))))  # black to white paint
        paint = paint if reflectivity is None else reflectivity
        body = Body(kind, height * scale, width * float(np.clip(rng.normal(1.0, 0.03), 0.92, 1.08)),
                    length * scale, paint, (0.0, 0.0))  # fmt: skip
    else:
        clothing = float(np.exp(rng.uniform(np.log(6.0), np.log(60.0))))  # dark to light clothing
        clothing = clothing if reflectivity is None else reflectivity
        body = Body(kind, height * scale, 0.259 * height * scale * build, length, clothing, (0.0, 0.0))
    low, high = envelope_bounds(body)
    centre = (low + high) / 2
    return dataclasses.replace(body, offset=(-float(centre[0]), -float(centre[1])))


def envelope(body: Body) -> tuple[float, float, float]:
    """(length, width, height) of the tight box round the shape over its whole gait."""
    low, high = envelope_bounds(body)
    size = high - low
    return float(size[0]), float(size[1]), float(high[2])


def envelope_bounds(body: Body) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest (x, y, z) the shape reaches over a stride at its usual pace (a walker who runs
    reaches beyond: a label is drawn for the usual gait)."""
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    fast = {"pedestrian": WALK_MPS, "cyclist": 6.0, "scooter": 5.0, "car": 10.0}[body.kind]
    stride = STRIDE_PER_LEG * 0.53 * body.height_m if body.kind == "pedestrian" else CRANK_DEVELOPMENT_M
    for travelled in np.linspace(0.0, stride, 24, endpoint=False):
        lo, hi = part_bounds(body.parts(float(travelled), fast))
        low, high = np.minimum(low, lo), np.maximum(high, hi)
    return low, high


def part_bounds(parts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned bounds of a set of primitives (exact for each kind)."""
    used = parts[parts[:, 0] != UNUSED]
    a, b, r = used[:, 1:4], used[:, 4:7], used[:, 7:8]
    box = used[:, 0] == BOX
    axis = b - a
    norm = np.linalg.norm(axis, axis=1, keepdims=True)
    unit = np.divide(axis, norm, out=np.zeros_like(axis), where=norm > 1e-12)
    # a disc of radius r about axis u reaches r·sqrt(1 - u_i²) along axis i; a sphere reaches r
    reach = np.where((used[:, 0] == CYLINDER)[:, None], r * np.sqrt(np.clip(1 - unit**2, 0, 1)), r)
    low = np.where(box[:, None], a - b, np.minimum(a, b) - reach)
    high = np.where(box[:, None], a + b, np.maximum(a, b) + reach)
    return low.min(axis=0), high.max(axis=0)


def swing_rad(speed_mps: float) -> float:
    """Half-angle a walker's legs swing through at ``speed_mps`` (none standing)."""
    return float(min(MAX_SWING_RAD, SWING_RAD_AT_WALK * max(speed_mps, 0.0) / WALK_MPS))


def _rows(rows: list[tuple[float, ...]]) -> np.ndarray:
    out = np.full((MAX_PARTS, PART_COLUMNS), 0.0)
    out[:, 0] = UNUSED
    out[: len(rows)] = rows
    return out


def _pedestrian(body: Body, travelled_m: float, speed_mps: float) -> np.ndarray:
    h, w, cloth = body.height_m, body.width_m, body.reflectivity
    leg = 0.53 * h  # hip height
    phase = 2 * np.pi * travelled_m / (STRIDE_PER_LEG * leg)
    swing = swing_rad(speed_mps)
    leg_r, arm_r, torso_r = 0.06 * h / 1.75, 0.045 * h / 1.75, 0.11 * h / 1.75
    hip_y, shoulder_z = 0.095 * w / 0.45, 0.818 * h
    head_r = 0.065 * h
    arm = 0.40 * h
    rows: list[tuple[float, ...]] = []
    for side, sign in ((0.0, 1.0), (np.pi, -1.0)):
        angle = swing * np.sin(phase + side)  # forward positive; the two legs opposite
        reach = leg - leg_r
        rows.append((CAPSULE, 0.0, sign * hip_y, leg, reach * np.sin(angle), sign * hip_y,
                     leg - reach * np.cos(angle), leg_r, cloth))  # fmt: skip
        arm_angle = -0.7 * angle  # each arm against its own side's leg
        y = sign * (w / 2 - arm_r)
        rows.append((CAPSULE, 0.0, y, shoulder_z, arm * np.sin(arm_angle), y,
                     shoulder_z - arm * np.cos(arm_angle), arm_r, cloth))  # fmt: skip
        # torso: two vertical capsules side by side, a rounded chest as wide as the shoulders allow
        ty = sign * (w / 2 - 2 * arm_r - torso_r)
        rows.append((CAPSULE, 0.0, ty, leg + torso_r, 0.0, ty, shoulder_z - 0.3 * torso_r, torso_r, cloth))
    rows.append((CAPSULE, 0.0, 0.0, shoulder_z, 0.0, 0.0, h - head_r, 0.05 * h / 1.75, SKIN))  # neck
    rows.append((CAPSULE, 0.0, 0.0, h - head_r, 0.0, 0.0, h - head_r, head_r, SKIN))
    return _rows(rows)


def _knee(hip: np.ndarray, foot: np.ndarray, thigh: float, shank: float) -> np.ndarray:
    """The knee of a two-link leg from ``hip`` to ``foot``, bent forward (+x) in its own plane."""
    d = foot - hip
    dist = float(np.linalg.norm(d))
    if dist >= thigh + shank - 1e-9:
        return hip + d * thigh / (thigh + shank)
    along = (thigh**2 - shank**2 + dist**2) / (2 * dist)
    up = np.sqrt(max(thigh**2 - along**2, 0.0))
    forward = np.array([-d[2], 0.0, d[0]]) / max(np.hypot(d[0], d[2]), 1e-9)  # ⟂ in the x–z plane
    if forward[0] < 0:
        forward = -forward
    return hip + d / dist * along + forward * up


def _rider_legs(rows: list, hip: np.ndarray, feet: list[np.ndarray], h: float, cloth: float) -> None:
    thigh = shank = 0.25 * h
    r = 0.06 * h / 1.75
    for foot in feet:
        side_hip = np.array([hip[0], np.sign(foot[1]) * 0.1, hip[2]])
        knee = _knee(side_hip, foot, thigh, shank)
        rows.append((CAPSULE, *side_hip, *knee, r, cloth))
        rows.append((CAPSULE, *knee, *foot, r * 0.85, cloth))


def _rider_upper(
    rows: list, hip: np.ndarray, shoulder: np.ndarray, hands: list, h: float, cloth: float
) -> None:
    torso_r = 0.14 * h / 1.75
    rows.append((CAPSULE, *hip, *shoulder, torso_r, cloth))
    head_r = 0.065 * h
    head = shoulder + np.array([0.08, 0.0, 0.1 * h])
    rows.append((CAPSULE, *head, *head, head_r, SKIN))
    for hand in hands:
        s = np.array([shoulder[0], np.sign(hand[1]) * 0.17 * h / 1.75, shoulder[2]])
        rows.append((CAPSULE, *s, *hand, 0.04 * h / 1.75, cloth))


def _cyclist(body: Body, travelled_m: float, speed_mps: float) -> np.ndarray:
    h, cloth = body.height_m, body.reflectivity
    wheel_r, base = 0.34, 1.05
    rear, front = np.array([-base / 2, 0.0, wheel_r]), np.array([base / 2, 0.0, wheel_r])
    crank = np.array([-0.05, 0.0, 0.30])
    seat = np.array([-0.28, 0.0, 0.55 * h])
    bar = np.array([0.40, 0.0, 0.58 * h])
    rows: list[tuple[float, ...]] = []
    for hub in (rear, front):
        rows.append((CYLINDER, hub[0], -0.02, hub[2], hub[0], 0.02, hub[2], wheel_r, TYRE * 2))
    tube = 0.025
    for a, b in ((rear, seat), (seat, crank), (crank, rear), (seat, bar), (crank, bar), (bar, front)):
        rows.append((CAPSULE, *a, *b, tube, 60.0))
    rows.append((CAPSULE, bar[0], -0.28, bar[2], bar[0], 0.28, bar[2], tube, 60.0))
    turn = 2 * np.pi * travelled_m / CRANK_DEVELOPMENT_M
    feet = [crank + np.array([0.17 * np.cos(turn + k * np.pi), s * 0.11, 0.17 * np.sin(turn + k * np.pi)])
            for k, s in ((0, 1.0), (1, -1.0))]  # fmt: skip
    hip = seat + np.array([0.0, 0.0, 0.05])
    _rider_legs(rows, hip, feet, h, cloth)
    shoulder = hip + np.array([0.30, 0.0, 0.25 * h])
    hands = [bar + np.array([0.0, 0.25, 0.02]), bar + np.array([0.0, -0.25, 0.02])]
    _rider_upper(rows, hip, shoulder, hands, h, cloth)
    return _rows(rows)


def _scooter(body: Body, travelled_m: float, speed_mps: float) -> np.ndarray:
    h, cloth = body.height_m, body.reflectivity
    rider = h - 0.14  # standing on the deck
    wheel_r = 0.10
    rows: list[tuple[float, ...]] = [
        (BOX, 0.0, 0.0, 0.11, 0.38, 0.08, 0.03, 0.0, 40.0),  # deck
        (CYLINDER, -0.42, -0.02, wheel_r, -0.42, 0.02, wheel_r, wheel_r, TYRE),
        (CYLINDER, 0.45, -0.02, wheel_r, 0.45, 0.02, wheel_r, wheel_r, TYRE),
        (CAPSULE, 0.45, 0.0, wheel_r, 0.38, 0.0, 0.14 + 0.55 * rider, 0.025, 60.0),  # stem
        (CAPSULE, 0.38, -0.25, 0.14 + 0.55 * rider, 0.38, 0.25, 0.14 + 0.55 * rider, 0.02, 60.0),
    ]
    hip = np.array([-0.05, 0.0, 0.14 + 0.53 * rider])
    feet = [np.array([0.12, 0.06, 0.20]), np.array([-0.18, -0.06, 0.20])]  # one foot ahead of the other
    _rider_legs(rows, hip, feet, rider, cloth)
    shoulder = hip + np.array([0.06, 0.0, 0.29 * rider])
    grip = 0.14 + 0.55 * rider
    _rider_upper(
        rows, hip, shoulder, [np.array([0.38, 0.24, grip]), np.array([0.38, -0.24, grip])], rider, cloth
    )
    return _rows(rows)


def _car(body: Body, travelled_m: float, speed_mps: float) -> np.ndarray:
    length, width, height, paint = body.length_m, body.width_m, body.height_m, body.reflectivity
    wheel_r = 0.32 * height / 1.5
    sill, belt = 0.28 * height / 1.5, 0.62 * height
    nose_r = (belt - sill) / 2
    half_w = width / 2
    rows: list[tuple[float, ...]] = [
        # the body below the windows, its ends rounded by a bumper across the width
        (BOX, 0.0, 0.0, (sill + belt) / 2, length / 2 - nose_r, half_w, (belt - sill) / 2, 0.0, paint),
        (
            CAPSULE,
            length / 2 - nose_r,
            -(half_w - nose_r),
            sill + nose_r,
            length / 2 - nose_r,
            half_w - nose_r,
            sill + nose_r,
            nose_r,
            paint,
        ),
        (
            CAPSULE,
            -(length / 2 - nose_r),
            -(half_w - nose_r),
            sill + nose_r,
            -(length / 2 - nose_r),
            half_w - nose_r,
            sill + nose_r,
            nose_r,
            paint,
        ),
    ]
    cabin_front, cabin_rear = 0.20 * length, -0.33 * length
    roof = 0.05 * height
    cabin_x, cabin_half = (cabin_front + cabin_rear) / 2, (cabin_front - cabin_rear) / 2
    rows.append((BOX, cabin_x, 0.0, (belt + height - roof) / 2, cabin_half, half_w - 0.08,
                 (height - roof - belt) / 2, 0.0, WINDOW))  # fmt: skip
    rows.append((BOX, cabin_x, 0.0, height - roof / 2, cabin_half - 0.1, half_w - 0.1, roof / 2, 0.0, paint))
    for x in (length / 2 - 0.85 * length / 4.5, -(length / 2 - 0.85 * length / 4.5)):
        for sign in (1.0, -1.0):
            y0, y1 = sign * (half_w - 0.22), sign * (half_w - 0.01)
            rows.append((CYLINDER, x, y0, wheel_r, x, y1, wheel_r, wheel_r, TYRE))
    return _rows(rows)


_POSE = {"pedestrian": _pedestrian, "cyclist": _cyclist, "scooter": _scooter, "car": _car}
