"""Small geometric value types shared by messages. Right-handed, z up, metres, (x, y, z, w) quaternions."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

IDENTITY_QUAT: Quat = (0.0, 0.0, 0.0, 1.0)


class Pose(BaseModel):
    """A rigid pose: maps points of a child frame into its parent frame (p_parent = R p_child + t)."""

    model_config = ConfigDict(extra="forbid")

    position_m: Vec3 = Field(default=(0.0, 0.0, 0.0), description="translation t, metres")
    orientation_xyzw: Quat = Field(
        default=IDENTITY_QUAT, description="rotation R as a unit quaternion (x, y, z, w)"
    )

    @field_validator("orientation_xyzw")
    @classmethod
    def _unit(cls, q: Quat) -> Quat:
        norm = math.sqrt(sum(c * c for c in q))
        if not math.isfinite(norm) or abs(norm - 1.0) > 1e-3:
            raise ValueError(f"orientation must be a unit quaternion, its norm is {norm:.6g}")
        return q

    @field_validator("position_m")
    @classmethod
    def _finite(cls, p: Vec3) -> Vec3:
        if not all(math.isfinite(c) for c in p):
            raise ValueError("position must be finite")
        return p
