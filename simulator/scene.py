"""Scenes in YAML: static geometry, roadside sensors and moving agents with randomisable speeds.

Units: metres, seconds, degrees; site frame right-handed, z up. Shipped scenes are addressable by name
(``ped_scooter``, ``ped_vehicle``, ``busy``) or by a path to a YAML file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from scipy.spatial.transform import Rotation

from shared.errors import ConfigError
from shared.topics import check_chunk
from simulator.shapes import Shapes

SCENES_DIR = Path(__file__).parent / "scenes"

AgentKind = Literal["pedestrian", "scooter", "cyclist", "car"]
# (length, width, height) in metres; the scooter includes its rider
DEFAULT_SIZE_M: dict[str, tuple[float, float, float]] = {
    "pedestrian": (0.5, 0.5, 1.75),
    "scooter": (1.1, 0.6, 1.8),
    "cyclist": (1.8, 0.6, 1.7),
    "car": (4.5, 1.8, 1.5),
}
# comfortable braking to a stop at the end of a path (nobody stops dead from speed)
DEFAULT_BRAKE_MPS2: dict[str, float] = {"pedestrian": 1.5, "scooter": 2.0, "cyclist": 2.0, "car": 3.0}
# reflectivity 0-255 as a VLP-16 reports it
SURFACE_REFLECTIVITY: dict[str, int] = {
    "asphalt": 12,
    "concrete": 40,
    "brick": 30,
    "glass": 5,
    "metal": 80,
    "painted_metal": 60,
    "clothing": 25,
    "vegetation": 20,
    "retroreflector": 250,
}
DEFAULT_SURFACE = {
    "pedestrian": "clothing",
    "scooter": "painted_metal",
    "cyclist": "clothing",
    "car": "painted_metal",
}


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Distribution(_Model):
    """A value drawn per trial: normal(mean, sd), clipped to [min, max]."""

    mean: float
    sd: float = Field(default=0.0, ge=0.0)
    min: float | None = None
    max: float | None = None

    def draw(self, rng: np.random.Generator) -> float:
        value = float(rng.normal(self.mean, self.sd)) if self.sd > 0 else self.mean
        if self.min is not None:
            value = max(self.min, value)
        if self.max is not None:
            value = min(self.max, value)
        return value


class Ground(_Model):
    """The road surface: z = z_m + slope_x·x + slope_y·y (a sloped road is a plane, not z = 0)."""

    z_m: float = 0.0
    slope_x: float = 0.0
    slope_y: float = 0.0
    surface: str = "asphalt"

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | float:
        return self.z_m + self.slope_x * x + self.slope_y * y


class StaticBox(_Model):
    """A building, wall or parked car: an upright box that occludes."""

    kind: Literal["box"] = "box"
    name: str = ""
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float] = Field(description="length (along yaw), width, height")
    yaw_deg: float = 0.0
    surface: str = "concrete"


class Pole(_Model):
    kind: Literal["pole"] = "pole"
    name: str = ""
    position_m: tuple[float, float]
    radius_m: float = Field(default=0.08, gt=0)
    height_m: float = Field(default=4.0, gt=0)
    surface: str = "metal"


class SensorSpec(_Model):
    id: str = "vlp16"
    model: Literal["VLP-16", "VLP-32C", "HDL-32E"] = "VLP-16"
    position_m: tuple[float, float, float] = (0.0, 0.0, 3.0)
    yaw_deg: float = 0.0
    # A sensor mounted off level (a pole that leans, a bracket not quite square): its frame is
    # Rz(yaw) Ry(pitch) Rx(roll) of the site's
    roll_deg: float = Field(default=0.0, ge=-30.0, le=30.0)
    pitch_deg: float = Field(default=0.0, ge=-30.0, le=30.0)
    rpm: float = Field(default=600.0, ge=300.0, le=1200.0)
    return_mode: Literal["strongest", "last", "dual"] = "strongest"
    range_noise_m: float = Field(default=0.02, ge=0.0, description="σ of the range noise")
    dropout: float = Field(default=0.0, ge=0.0, le=1.0, description="chance a return is lost at any range")
    sparse_from_m: float = Field(
        default=50.0, gt=0, description="returns thin out linearly beyond this range"
    )
    max_range_m: float = Field(default=100.0, gt=0)
    reference_reflectivity: float = Field(
        default=float(SURFACE_REFLECTIVITY["clothing"]),
        gt=0,
        description="a surface this bright thins out from sparse_from_m to max_range_m; a darker one "
        "sooner, a brighter one later (reach ∝ √reflectivity)",
    )
    mixed_pixel_share: float = Field(
        default=0.0,
        ge=0.0,
        le=1.0,
        description="share of beams straddling a depth edge that return a range between the two surfaces",
    )

    @field_validator("id")
    @classmethod
    def _id(cls, value: str) -> str:
        return check_chunk(value, "sensor id")

    def rotation(self) -> np.ndarray:
        """sensor frame -> site frame: Rz(yaw) Ry(pitch) Rx(roll)."""
        if self.roll_deg == 0.0 and self.pitch_deg == 0.0:  # level: in closed form, as it always was
            yaw = np.deg2rad(self.yaw_deg)
            return np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0, 0, 1.0]])
        angles = [self.yaw_deg, self.pitch_deg, self.roll_deg]
        return np.asarray(Rotation.from_euler("ZYX", angles, degrees=True).as_matrix())


class Agent(_Model):
    """A road user following waypoints at a speed drawn per trial (optionally after a delay and a ramp)."""

    id: str
    kind: AgentKind
    path_m: list[tuple[float, float]] = Field(
        min_length=2,
        description="waypoints (x, y) on the ground; each corner is driven as the arc tangent to both "
        "segments (simulator.motion.rounded_corners)",
    )
    speed_mps: Distribution
    start_s: Distribution = Field(default_factory=lambda: Distribution(mean=0.0))
    accel_mps2: float | None = Field(
        default=None, gt=0, description="ramp from rest; none = at speed from start"
    )
    brake_mps2: float | None = Field(
        default=None, gt=0, description="braking to a stop at the path's end; none = the kind's usual"
    )
    size_m: tuple[float, float, float] | None = None
    surface: str | None = None
    wears_headset: bool = Field(default=False, description="this agent wears an AR headset")
    passing: bool = Field(
        default=False,
        description="traffic passing through: in the scene from its start until it reaches its path's "
        "end, at speed (no braking, not standing at either end before or after)",
    )

    @field_validator("id")
    @classmethod
    def _id(cls, value: str) -> str:
        return check_chunk(value, "agent id")

    @property
    def size(self) -> tuple[float, float, float]:
        return self.size_m or DEFAULT_SIZE_M[self.kind]

    @property
    def brake(self) -> float:
        return self.brake_mps2 or DEFAULT_BRAKE_MPS2[self.kind]

    @property
    def reflectivity(self) -> int:
        return SURFACE_REFLECTIVITY[self.surface or DEFAULT_SURFACE[self.kind]]


class Flow(_Model):
    """Road users of one kind arriving on one path again and again (ordinary traffic): arrivals a
    Poisson process with mean gap ``every_s`` (at least ``min_gap_s`` apart) from before the trial
    begins — the road is busy at t = 0 — until ``until_s``; each one passing (``Agent.passing``) at a
    speed drawn per arrival. Its agents are ``<id>-<k>``."""

    id: str
    kind: AgentKind
    path_m: list[tuple[float, float]] = Field(min_length=2)
    speed_mps: Distribution
    every_s: float = Field(gt=0)
    min_gap_s: float = Field(default=1.0, ge=0)
    until_s: float = Field(default=60.0, gt=0)
    size_m: tuple[float, float, float] | None = None
    surface: str | None = None
    wears_headset: bool = False

    @field_validator("id")
    @classmethod
    def _id(cls, value: str) -> str:
        return check_chunk(value, "flow id")

    def arrivals(self, rng: np.random.Generator, lead_s: float) -> list[float]:
        """Arrival times from ``-lead_s`` to ``until_s``."""
        out, t = [], -lead_s + float(rng.uniform(0.0, self.every_s))
        while t < self.until_s:
            out.append(t)
            t += self.min_gap_s + float(rng.exponential(max(self.every_s - self.min_gap_s, 1e-3)))
        return out


RecordedKind = Literal["pedestrian", "cyclist"]
RECORDED_KINDS: tuple[RecordedKind, ...] = ("pedestrian", "cyclist")
# The shared set of recorded trajectories beside a checkout (../shared/testdata/trajectories)
DEFAULT_TRAJECTORIES = Path(__file__).resolve().parents[2] / "shared" / "testdata" / "trajectories"


class RecordedAgents(_Model):
    """Agents that replay recorded road users (``simulator.recorded``), drawn per seed from a folder."""

    folder: str | None = Field(
        default=None,
        description="trajectory folder (VRU layout and/or obsmat.txt files); none: the shared set",
    )
    kinds: list[RecordedKind] = Field(default_factory=lambda: list(RECORDED_KINDS))
    subsets: list[str] | None = Field(default=None, description="only these subsets (e.g. starting, eth)")
    split: Literal["all", "a", "b"] = Field(
        default="all",
        description="all recordings, or one of two halves by file (a stable hash of its name): "
        "tune on one, report on the other",
    )
    concurrent: int = Field(default=15, ge=1, le=200, description="agents in the scene at any time")
    horizon_s: float = Field(default=60.0, gt=0, description="agents are scheduled over this long")
    first_at_s: float = Field(
        default=3.0,
        ge=0,
        description="the first agents enter from then (the site is empty while a detector learns it)",
    )
    ring_m: tuple[float, float] = Field(
        default=(4.0, 28.0), description="each recording's midpoint lands this far from the first sensor"
    )

    @model_validator(mode="after")
    def _ring(self) -> RecordedAgents:
        if not 0 <= self.ring_m[0] < self.ring_m[1]:
            raise ValueError(f"ring_m must be (inner, outer) with 0 <= inner < outer, got {self.ring_m}")
        return self

    def path(self) -> Path:
        return Path(self.folder) if self.folder is not None else DEFAULT_TRAJECTORIES


class Scene(_Model):
    name: str
    description: str = ""
    ground: Ground = Field(default_factory=Ground)
    static: list[StaticBox | Pole] = Field(default_factory=list)
    sensors: list[SensorSpec] = Field(min_length=1)
    agents: list[Agent] = Field(default_factory=list)
    traffic: list[Flow] = Field(default_factory=list, description="road users arriving again and again")
    conflicts: list[tuple[str, str]] = Field(default_factory=list, description="agent pairs meant to meet")
    recorded: RecordedAgents | None = Field(default=None, description="agents replaying recorded road users")
    shapes: Shapes = Field(
        default="boxes",
        description="road users shaped as bodies, riders and cars (simulator.shapes), or as plain boxes",
    )

    @model_validator(mode="after")
    def _consistent(self) -> Scene:
        ids = [a.id for a in self.agents]
        if len(ids) != len(set(ids)):
            raise ValueError(f"agent ids must be unique, got {ids}")
        for pair in self.conflicts:
            missing = set(pair) - set(ids)
            if missing:
                raise ValueError(f"conflict {pair} names unknown agents {sorted(missing)}")
        flows = [f.id for f in self.traffic]
        if len(flows) != len(set(flows)):
            raise ValueError(f"flow ids must be unique, got {flows}")
        surfaces = {s.surface for s in self.static} | {a.surface for a in self.agents if a.surface}
        surfaces |= {f.surface for f in self.traffic if f.surface}
        unknown = surfaces - set(SURFACE_REFLECTIVITY)
        if unknown:
            raise ValueError(f"unknown surfaces {sorted(unknown)}; known: {sorted(SURFACE_REFLECTIVITY)}")
        return self


def shipped_scenes() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.yaml"))


def load_scene(name_or_path: str | Path) -> Scene:
    """A shipped scene by name, or a YAML file by path. Raises ``ConfigError`` naming what is wrong."""
    path = Path(name_or_path)
    if not path.suffix and (SCENES_DIR / f"{name_or_path}.yaml").is_file():
        path = SCENES_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ConfigError(
            f"scene {name_or_path!r} is neither a shipped scene ({', '.join(shipped_scenes())}) "
            "nor a YAML file"
        )
    try:
        data = yaml.safe_load(path.read_text())
        return Scene.model_validate(data)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {exc}") from None
    except ValidationError as exc:
        lines = [f"  {'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise ConfigError(f"{path}: invalid scene\n" + "\n".join(lines)) from None
