"""Where every agent is at any time: arc length along its waypoints, by its drawn speed profile."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np

from simulator.scene import SURFACE_REFLECTIVITY, Agent, Flow, Ground, Scene
from simulator.shapes import Body, draw_body, envelope

# How far from a waypoint its corner's rounding may begin: a road vehicle or a rider cannot turn on the
# spot (its heading changes along an arc), a walker turns within a step or two
CORNER_REACH_M = {"pedestrian": 0.5}
CORNER_STEP_RAD = np.deg2rad(1.0)  # an arc is walked as chords that each turn at most this


def rounded_corners(vertices: np.ndarray, reach_m: float = np.inf) -> np.ndarray:
    """The polyline with each corner replaced by the circular arc tangent to both of its segments, the
    arc starting at most ``reach_m`` before the corner and at most halfway along either segment (so that
    neighbouring arcs never overlap), as chords turning at most ``CORNER_STEP_RAD`` each.

    A path drawn as waypoints turns by a step at each one: walked as it is, a car's heading (and its
    true velocity) jumped by the corner's angle from one instant to the next, which no vehicle does and
    no tracker can follow; a curve given as a chain of chords (ped_vehicle's arc, 10° a chord) comes out
    as the circle it approximates."""
    if len(vertices) < 3:
        return vertices
    out = [vertices[0]]
    for i in range(1, len(vertices) - 1):
        a, corner, b = vertices[i - 1], vertices[i], vertices[i + 1]
        u, w = corner - a, b - corner
        lu, lw = float(np.hypot(*u)), float(np.hypot(*w))
        if lu < 1e-9 or lw < 1e-9:
            continue
        u, w = u / lu, w / lw
        turn = float(np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w))  # signed, left positive
        if abs(turn) < 1e-6:
            out.append(corner)
            continue
        tangent = min(reach_m, 0.5 * lu, 0.5 * lw)
        radius = tangent / np.tan(abs(turn) / 2)
        normal = np.sign(turn) * np.array([-u[1], u[0]])  # towards the arc's centre
        centre = corner - tangent * u + radius * normal
        start = np.arctan2(*(corner - tangent * u - centre)[::-1])
        steps = max(1, int(np.ceil(abs(turn) / CORNER_STEP_RAD)))
        angles = start + np.linspace(0.0, turn, steps + 1)
        out.extend(centre + radius * np.column_stack([np.cos(angles), np.sin(angles)]))
    out.append(vertices[-1])
    points = np.asarray(out)
    keep = np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > 1e-9])
    return points[keep]


@dataclass(frozen=True)
class Trajectory:
    """One agent in one trial: a polyline walked from ``start_s`` at ``speed_mps`` (after a ramp)."""

    agent: Agent
    speed_mps: float
    start_s: float
    vertices: np.ndarray  # (V, 2)
    cumulative_m: np.ndarray  # (V,) arc length at each vertex
    body: Body | None = None  # its shape (None: its box)

    @classmethod
    def of(cls, agent: Agent, rng: np.random.Generator) -> Trajectory:
        vertices = rounded_corners(
            np.asarray(agent.path_m, np.float64), CORNER_REACH_M.get(agent.kind, np.inf)
        )
        seg = np.linalg.norm(np.diff(vertices, axis=0), axis=1)
        return cls(
            agent,
            max(0.05, agent.speed_mps.draw(rng)),
            agent.start_s.draw(rng),
            vertices,
            np.concatenate([[0.0], np.cumsum(seg)]),
        )

    subset = None  # recorded agents (simulator.recorded) name the manoeuvre their recording holds

    def present(self, t: np.ndarray) -> np.ndarray:
        """Whether the agent is in the scene at ``t``: a waypoint agent always is, passing traffic from
        its start until it reaches its path's end."""
        if not self.agent.passing:
            return np.ones(np.shape(t), bool)
        t = np.asarray(t, np.float64)
        return (t >= self.start_s) & (self.distance(t) < self.length_m)

    scored = present  # and is scored whenever it is eligible

    @property
    def length_m(self) -> float:
        return float(self.cumulative_m[-1])

    def _profile(self) -> tuple[float, float, float, float]:
        """(ramp time, ramp distance, time braking starts, distance it starts at), from ``start_s``.

        The agent accelerates from rest at ``accel_mps2`` (at speed at once without one), cruises, and
        brakes at the kind's rate to stop at the path's end; on a path too short for both it does not
        brake (stops at the end)."""
        v, a, b = self.speed_mps, self.agent.accel_mps2, self.agent.brake
        t_ramp, d_ramp = (v / a, 0.5 * v * v / a) if a is not None else (0.0, 0.0)
        d_brake_start = self.length_m - 0.5 * v * v / b
        if self.agent.passing or d_brake_start < d_ramp:  # passing traffic leaves at speed
            return t_ramp, d_ramp, np.inf, self.length_m
        return t_ramp, d_ramp, t_ramp + (d_brake_start - d_ramp) / v, d_brake_start

    def distance(self, t: np.ndarray) -> np.ndarray:
        """Arc length travelled at times ``t`` (clamped to the path)."""
        tau = np.maximum(0.0, np.asarray(t, np.float64) - self.start_s)
        v, a, b = self.speed_mps, self.agent.accel_mps2, self.agent.brake
        t_ramp, d_ramp, t_brake, d_brake = self._profile()
        s = v * tau if a is None else np.where(tau < t_ramp, 0.5 * a * tau**2, d_ramp + v * (tau - t_ramp))
        braking = np.minimum(np.maximum(tau - t_brake, 0.0), v / b)
        s = np.where(tau > t_brake, d_brake + v * braking - 0.5 * b * braking**2, s)
        return np.minimum(s, self.length_m)

    def travelled(self, t: np.ndarray) -> np.ndarray:
        """Distance walked or ridden by ``t`` (what a gait's phase follows)."""
        return self.distance(t)

    def speed(self, t: np.ndarray) -> np.ndarray:
        tau = np.asarray(t, np.float64) - self.start_s
        a, b = self.agent.accel_mps2, self.agent.brake
        _, _, t_brake, _ = self._profile()
        v = (
            np.full(np.shape(tau), self.speed_mps)
            if a is None
            else np.minimum(self.speed_mps, a * np.maximum(tau, 0))
        )
        v = np.where(tau > t_brake, np.maximum(0.0, self.speed_mps - b * (tau - t_brake)), v)
        moving = (tau > 0) & (self.distance(t) < self.length_m)
        return np.where(moving, v, 0.0)

    def state(self, t: np.ndarray, ground: Ground) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Box centre (N, 3), velocity (N, 3) and heading (N,) at times ``t``."""
        s = np.atleast_1d(self.distance(t))
        seg = np.clip(np.searchsorted(self.cumulative_m, s, side="right") - 1, 0, len(self.vertices) - 2)
        p0, p1 = self.vertices[seg], self.vertices[seg + 1]
        along = p1 - p0
        length = np.linalg.norm(along, axis=1)
        unit = along / np.maximum(length, 1e-9)[:, None]
        xy = p0 + unit * (s - self.cumulative_m[seg])[:, None]
        height = self.agent.size[2]
        z = np.asarray(ground.height(xy[:, 0], xy[:, 1])) + height / 2
        centre = np.column_stack([xy, z])
        speed = np.atleast_1d(self.speed(t))
        velocity = np.column_stack([unit * speed[:, None], np.zeros(len(s))])
        heading = np.arctan2(unit[:, 1], unit[:, 0])
        return centre, velocity, heading


class AgentMotion(Protocol):
    """What the sensor model and the evaluations ask of an agent's motion (``Trajectory`` follows
    waypoints; ``simulator.recorded.RecordedTrajectory`` replays a recorded road user)."""

    @property
    def agent(self) -> Agent: ...
    @property
    def subset(self) -> str | None: ...
    @property
    def body(self) -> Body | None: ...
    def travelled(self, t: np.ndarray) -> np.ndarray: ...
    def present(self, t: np.ndarray) -> np.ndarray: ...
    def scored(self, t: np.ndarray) -> np.ndarray: ...
    def speed(self, t: np.ndarray) -> np.ndarray: ...
    def state(self, t: np.ndarray, ground: Ground) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


_M = TypeVar("_M", bound=Any)  # a dataclass of motion: Trajectory or recorded.RecordedTrajectory


def trial(scene: Scene, seed: int) -> list[Trajectory]:
    """Every waypoint agent's trajectory for one seeded trial (deterministic per seed), shaped as the
    scene says."""
    rng = np.random.default_rng(seed)
    motions = [Trajectory.of(agent, rng) for agent in scene.agents]
    for k, flow in enumerate(scene.traffic):  # a stream of their own: the agents' draws do not move
        motions += flow_trajectories(flow, np.random.default_rng([seed, 0xF10, k]))
    return with_bodies(motions, scene, seed, 0)


def flow_trajectories(flow: Flow, rng: np.random.Generator) -> list[Trajectory]:
    """One trial's arrivals of a flow, each an agent passing along the flow's path."""
    vertices = rounded_corners(np.asarray(flow.path_m, np.float64), CORNER_REACH_M.get(flow.kind, np.inf))
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(vertices, axis=0), axis=1))])
    lead = float(cumulative[-1]) / max(flow.speed_mps.min or flow.speed_mps.mean / 2, 0.1)
    out = []
    for k, start in enumerate(flow.arrivals(rng, lead)):
        agent = Agent(
            id=f"{flow.id}-{k}",
            kind=flow.kind,
            path_m=flow.path_m,
            speed_mps=flow.speed_mps,
            size_m=flow.size_m,
            surface=flow.surface,
            wears_headset=flow.wears_headset,
            passing=True,
        )
        speed = max(0.05, flow.speed_mps.draw(rng))
        if start + float(cumulative[-1]) / speed > 0.0:  # not gone before the trial begins
            out.append(Trajectory(agent, speed, start, vertices, cumulative))
    return out


def agents_of(scene: Scene, seed: int) -> list[AgentMotion]:
    """The trial's waypoint agents, then its recorded ones (``scene.recorded``), deterministic per seed."""
    motions: list[AgentMotion] = list(trial(scene, seed))
    if scene.recorded is not None:
        from simulator.recorded import schedule

        placed = schedule(scene.recorded, seed, np.asarray(scene.sensors[0].position_m[:2]), scene.static)
        shaped = with_bodies(placed, scene, seed, len(motions))
        motions += shaped
    return motions


def with_bodies(motions: list[_M], scene: Scene, seed: int, first: int) -> list[_M]:
    """Each motion with a body drawn for it (its own random stream per agent: the other draws of a
    trial do not move) and its agent's box the tight box of that body; unchanged with boxes."""
    if scene.shapes == "boxes":
        return motions
    out = []
    for k, motion in enumerate(motions, start=first):
        agent = motion.agent
        surface = SURFACE_REFLECTIVITY[agent.surface] if agent.surface else None
        body = draw_body(agent.kind, agent.size, surface, np.random.default_rng([seed, 0xB0D1, k]))
        shaped = agent.model_copy(update={"size_m": envelope(body)})
        out.append(dataclasses.replace(motion, agent=shaped, body=body))
    return out


def _corners(centre: np.ndarray, heading: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return np.asarray(centre[:2] + local @ np.array([[c, s], [-s, c]]))


def colliding(trajectories: Sequence[AgentMotion], t: float, ground: Ground) -> np.ndarray:
    """Per agent: whether its footprint intersects another agent's at ``t`` (separating-axis test).

    The scenes do not steer agents round each other, so in some trials a car drives through a
    pedestrian: two bodies in one place, which no sensor can tell apart."""
    here = [k for k, traj in enumerate(trajectories) if traj.present(np.array([t]))[0]]
    boxes = {}
    for k in here:
        centre, _, heading = trajectories[k].state(np.array([t]), ground)
        boxes[k] = _corners(centre[0], float(heading[0]), *trajectories[k].agent.size[:2])
    out = np.zeros(len(trajectories), bool)
    for n, i in enumerate(here):
        for j in here[n + 1 :]:
            a, b = boxes[i], boxes[j]
            if np.abs(a.mean(axis=0) - b.mean(axis=0)).max() > 8.0:  # farther apart than two car lengths
                continue
            axes = np.vstack([np.diff(a[:3], axis=0), np.diff(b[:3], axis=0)])
            pa, pb = a @ axes.T, b @ axes.T
            if np.all((pa.max(axis=0) >= pb.min(axis=0)) & (pb.max(axis=0) >= pa.min(axis=0))):
                out[i] = out[j] = True
    return out
