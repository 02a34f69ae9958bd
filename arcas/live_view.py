"""What ``arcas up`` shows: services alive, LiDAR and background, tracks, headset calibration, live hazards.

The facts come from the services' status queryables (one ``get`` on ``status/**``) and from the
simulated headsets' log of what each would show; ``render`` turns them into a few lines, redrawn in
place on a terminal, or printed when they change otherwise.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from shared.bus import Bus
from shared.topics import Topics, parse_alive_key

REFRESH_S = 2.0


class AliveView:
    """The set of alive (service, instance) pairs, fed by a liveliness subscriber with history."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.alive: set[tuple[str, str]] = set()
        self.changes: list[tuple[str, str, bool]] = []

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            _, service, instance = parse_alive_key(str(sample.key_expr))
        except ValueError:
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            (self.alive.add if up else self.alive.discard)((service, instance))
            self.changes.append((service, instance, up))

    def take_changes(self) -> tuple[set[tuple[str, str]], list[tuple[str, str, bool]]]:
        with self._lock:
            changes, self.changes = self.changes, []
            return set(self.alive), changes


class LiveView:
    def __init__(self, bus: Bus, site: str, expected: list[str], headset_log: Path | None) -> None:
        self.bus = bus
        self.topics = Topics(site)
        self.site = site
        self.expected = expected
        self.headset_log = headset_log
        self._log_offset = 0
        self.headsets: dict[str, dict[str, Any]] = {}  # headset -> {"calibration": ..., "hazards": ...}
        self.statuses: dict[str, dict[str, Any]] = {}
        self._clouds: tuple[float, int] | None = None
        self.cloud_rate_hz = 0.0

    def refresh(self) -> None:
        self.statuses = {}
        for key, body in self.bus.get_json(f"{self.topics.prefix}/status/**", 1.5):
            try:
                _, service, _ = parse_alive_key(key)
            except ValueError:
                continue
            self.statuses[service] = body
        clouds = self.counter("lidar_ingest", "clouds_published")
        now = time.monotonic()
        if self._clouds is not None and now > self._clouds[0]:
            self.cloud_rate_hz = max(0.0, (clouds - self._clouds[1]) / (now - self._clouds[0]))
        self._clouds = (now, clouds)
        self._read_headset_log()

    def counter(self, service: str, name: str) -> int:
        return int(self.statuses.get(service, {}).get("counters", {}).get(name, 0))

    def state(self, service: str) -> dict[str, Any]:
        state: dict[str, Any] = self.statuses.get(service, {}).get("state", {})
        return state

    def _read_headset_log(self) -> None:
        if self.headset_log is None or not self.headset_log.exists():
            return
        with self.headset_log.open() as f:
            f.seek(self._log_offset)
            for line in f:
                if not line.endswith("\n"):
                    break  # a line still being written: read it next time
                self._log_offset += len(line.encode())
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if "headset" not in record:
                    continue  # the simulator's own records (a trial starting)
                entry = self.headsets.setdefault(record["headset"], {})
                for key in ("calibration", "hazards", "stale"):
                    if key in record:
                        entry[key] = record[key]
                        entry[f"{key}_t"] = record.get("t", 0.0)

    def lines(self, alive: set[str]) -> list[str]:
        marks = " ".join(f"{name} {'✓' if name in alive else '·'}" for name in self.expected)
        out = [f"services   {marks}"]
        background = self.state("detector").get("background", {})
        bg = ", ".join(f"{sensor} {state}" for sensor, state in background.items()) or "waiting for clouds"
        out.append(f"lidar      {self.cloud_rate_hz:4.1f} revolutions/s; background: {bg}")
        tracker = self.state("tracker")
        out.append(f"tracks     {tracker.get('confirmed', 0)} confirmed of {tracker.get('tracks', 0)}")
        out.append(f"paths      {describe_paths(self.state('paths'))}")
        gateway = self.state("tcp_gateway")
        out.append(f"gateway    {gateway.get('connections', 0)} headset(s) connected")
        calibration = self.state("calibration").get("headsets", {})
        for headset in sorted(set(calibration) | set(self.headsets)):
            cal = calibration.get(headset) or self.headsets.get(headset, {}).get("calibration") or {}
            status = cal.get("status", "?")
            text = f"headset    {headset}: {status}"
            if status == "collecting":
                text += f" — keep walking {cal.get('progress', 0.0):.0%}"
            if cal.get("rmse_m") is not None and status in ("calibrated", "drifting"):
                text += f" (rmse {cal['rmse_m']:.3f} m, ego track {cal.get('ego_track_id')})"
            if cal.get("failure_reason"):
                text += f" [{cal['failure_reason']}]"
            out.append(text)
            hazards = self.headsets.get(headset, {})
            if time.time() - hazards.get("hazards_t", 0.0) < 3.0:
                shown = (
                    "no LiDAR data" if hazards.get("stale") else describe_hazards(hazards.get("hazards", []))
                )
                out.append(f"  hazards  {shown}")
        return out


def describe_paths(state: dict[str, Any]) -> str:
    """The paths service's status as a line: the paths it knows per group, and the tracks they come from."""
    if not state:
        return "no paths service"
    found = state.get("paths", {})
    traces = state.get("traces", {})
    known = ", ".join(f"{n} {group}" for group, n in found.items() if n) or "none yet"
    return (
        f"{known} (from {sum(traces.values())} finished tracks; {state.get('open_tracks', 0)} being followed)"
    )


def describe_hazards(items: list[dict[str, Any]]) -> str:
    if not items:
        return "none"
    parts = []
    for item in sorted(items, key=lambda i: i.get("distance_m", 0.0))[:4]:
        text = f"{item.get('class')} #{item.get('id')} {item.get('distance_m', 0.0):.1f} m"
        ttc = item.get("ttc_other_s") if item.get("ttc_s") is None else item.get("ttc_s")
        if ttc is not None:
            text += f" TTC {ttc:.1f} s"
        cue = item.get("cue")
        text += f" {cue}" + (f" {item.get('side')}" if cue == "arrow" else "")
        if item.get("risk") != "low":
            text += f" ({item.get('risk')} risk)"
        parts.append(text)
    return "; ".join(parts)


def watch(
    bus: Bus,
    site: str,
    expected: list[str],
    headset_log: Path | None,
    live: bool,
    stop: threading.Event,
    say: Callable[[str], None],
    started: float,
    tick: Callable[[], None] | None = None,
) -> None:
    """Until ``stop``: the panel redrawn in place (``live``), else one line per change.

    ``expected`` are the processes that hold a liveliness token; ``tick`` runs every 0.25 s (the
    launcher polls its children there).
    """
    view = AliveView()
    watcher = bus.session.liveliness().declare_subscriber(
        Topics(site).alive("*", "*"), view.on_sample, history=True
    )
    wanted = {(name, "0") for name in expected}
    panel = LiveView(bus, site, expected, headset_log)
    all_up_reported = False
    printed: dict[str, str] = {}
    next_refresh = time.monotonic() + REFRESH_S
    try:
        while not stop.wait(0.25):
            if tick is not None:
                tick()
            alive, changes = view.take_changes()
            if not live:
                for service, instance, up in changes:
                    say(f"{'alive' if up else 'gone '}  {service}/{instance}")
            alive_names = {service for service, _ in alive}
            if set(expected) <= alive_names and not all_up_reported:
                if not live:
                    say(f"all {len(wanted)} processes alive — `arcas status` shows their counters")
                all_up_reported = True
            elif not set(expected) <= alive_names:
                all_up_reported = False
            if time.monotonic() < next_refresh:
                continue
            next_refresh = time.monotonic() + REFRESH_S
            panel.refresh()
            lines = panel.lines(alive_names)
            if live:
                header = f"ARCAS — site {site} — {time.monotonic() - started:5.0f} s — Ctrl-C stops"
                sys.stdout.write("\x1b[H\x1b[J" + "\n".join([header, *lines]) + "\n")
                sys.stdout.flush()
                continue
            for line in lines[1:]:  # services are reported as they come and go, above
                key = line.split(":")[0] if not line.startswith("  hazards") else "hazards"
                is_hazard = key == "hazards"
                stale = time.monotonic() - float(printed.get(key + "@", "0")) > 5.0
                if printed.get(key) != line and (not is_hazard or stale):
                    say(line.strip())
                    printed[key], printed[key + "@"] = line, str(time.monotonic())
    finally:
        watcher.undeclare()
