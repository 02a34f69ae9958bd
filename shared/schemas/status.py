"""What a service answers on its status queryable (as JSON)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class ServiceStatus(BaseModel):
    model_config = ConfigDict(extra="forbid")

    service: str
    instance: str
    version: str
    pid: int
    host: str
    started_s: float = Field(description="UNIX epoch seconds")
    uptime_s: float = Field(ge=0.0)
    counters: dict[str, int] = Field(default_factory=dict)
    rejected: dict[str, int] = Field(default_factory=dict, description="rejected inputs by reason")
    healthy: bool = Field(default=True, description="every loop of the service made progress lately")
    stalled: list[str] = Field(default_factory=list, description="the loops that did not (watchdog)")
    last_error: str | None = None
    last_error_s: float | None = None
    state: dict[str, Any] = Field(
        default_factory=dict, description="service-specific state, e.g. background model"
    )
