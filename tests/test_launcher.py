"""`arcas up` as a user runs it: all alive, a killed service comes back, Ctrl-C leaves nothing behind."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

from arcas.loopback import free_ports
from arcas.supervisor import BACKOFF_INITIAL_S, BACKOFF_MAX_S, STABLE_AFTER_S, next_backoff
from services import SERVICE_NAMES
from shared.bus import BusSettings, open_bus
from shared.topics import Topics, parse_alive_key
from tests.conftest import REPO, Processes, free_port, wait_until
from tests.foxglove_ws import FoxgloveClient
from tests.test_metrics import scrape

EXPECTED = {"router", *SERVICE_NAMES}


def test_backoff_doubles_up_to_a_cap_and_resets_after_a_stable_run() -> None:
    delays = []
    previous = None
    for _ in range(10):
        previous = next_backoff(previous, ran_for_s=0.1)
        delays.append(previous)
    assert delays[0] == BACKOFF_INITIAL_S and delays[1] == 2 * BACKOFF_INITIAL_S
    assert max(delays) == BACKOFF_MAX_S and delays == sorted(delays)
    assert next_backoff(BACKOFF_MAX_S, ran_for_s=STABLE_AFTER_S + 1) == BACKOFF_INITIAL_S
    # Killed from outside (a signal) is no crash loop: back at once, however often.
    assert next_backoff(BACKOFF_MAX_S, ran_for_s=0.1, signalled=True) == BACKOFF_INITIAL_S


def _alive(settings: BusSettings) -> set[str]:
    with open_bus(settings) as bus:
        return {parse_alive_key(k)[1] for k in bus.alive_keys(Topics(settings.site).alive("*", "*"), 1.0)}


def _status_cli(processes: Processes, endpoint: str, site: str) -> dict:
    proc = processes.python("-m", "arcas", "status", "--json", "--connect", endpoint, "--site", site)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.slow
def test_up_starts_everything_restarts_a_killed_service_and_stops_cleanly(
    processes: Processes, tmp_path: Path
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = BusSettings(site="uptest", connect=[endpoint])
    metrics = free_ports(len(SERVICE_NAMES))
    launcher = processes.python(
        "-m", "arcas", "up", "--listen", endpoint, "--site", "uptest", "--state-dir", str(tmp_path),
        "--gateway-port", str(free_port()), "--view", "lines", "--metrics", str(metrics),
        "--foxglove-port", str(free_port()), "--web-port", str(free_port()),
    )  # fmt: skip
    assert wait_until(lambda: _alive(settings) == EXPECTED, 40.0), launcher.poll()
    # every service on its own /metrics port, consecutive from --metrics
    served = [scrape(metrics + k)["arcas_healthy"][0].labels["service"] for k in range(len(SERVICE_NAMES))]
    assert served == list(SERVICE_NAMES)

    report = _status_cli(processes, endpoint, "uptest")
    rows = {r["service"]: r for r in report["services"]}
    assert set(rows) == EXPECTED
    for row in rows.values():
        assert row["alive"] is True and row["instance"] == "0" and row["uptime_s"] >= 0
        assert isinstance(row["counters"], dict)
    children = {p.pid for p in psutil.Process(launcher.pid).children(recursive=True)}
    assert {rows[name]["pid"] for name in EXPECTED} <= children

    # with no hardware the simulator is the LiDAR: its packets reach lidar_ingest and clouds the detector
    def clouds_flow() -> bool:
        rows = {r["service"]: r for r in _status_cli(processes, endpoint, "uptest")["services"]}
        return (
            rows["lidar_ingest"]["counters"].get("clouds_published", 0) > 5
            and rows["detector"]["counters"].get("clouds_received", 0) > 5
        )

    if not wait_until(clouds_flow, 60.0, interval_s=1.0):
        launcher.send_signal(signal.SIGINT)
        pytest.fail(f"no clouds within 60 s; arcas up said:\n{launcher.communicate(timeout=30)[0]}")

    # the same panel from another process on the router (what the compose file's `view` runs)
    viewer = processes.python(
        "-m", "arcas", "view", "--connect", endpoint, "--site", "uptest", "--view", "lines", "--duration", "5"
    )  # fmt: skip
    seen, _ = viewer.communicate(timeout=60)
    assert viewer.returncode == 0, seen
    assert f"all {len(SERVICE_NAMES)} processes alive" in seen and "lidar " in seen and "tracks " in seen, (
        seen
    )

    victim = rows["tracker"]["pid"]
    os.kill(victim, signal.SIGKILL)

    def restarted() -> bool:
        rows = {r["service"]: r for r in _status_cli(processes, endpoint, "uptest")["services"]}
        return "tracker" in rows and rows["tracker"]["pid"] not in (None, victim)

    assert wait_until(restarted, 30.0, interval_s=0.5)

    children = psutil.Process(launcher.pid).children(recursive=True)
    launcher.send_signal(signal.SIGINT)
    assert launcher.wait(20) == 0
    out = launcher.stdout.read()
    assert "tracker exited with -9; restarting" in out
    assert f"tracker http://127.0.0.1:{metrics + SERVICE_NAMES.index('tracker')}/metrics" in out
    assert f"all {len(SERVICE_NAMES) + 1} processes alive" in out  # the router too
    _, alive = psutil.wait_procs(children, timeout=5)
    assert alive == [], f"left behind: {alive}"


def test_help_describes_endpoints_and_config(processes: Processes) -> None:
    for command, words in [
        ("up", ["--listen", "--router-config", "--services", "endpoint"]),
        ("router", ["--listen", "--config", "--connect", "JSON5"]),
    ]:
        proc = processes.python("-m", "arcas", command, "--help")
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0
        for word in words:
            assert word in out, (command, word)


def test_unknown_command_exits_2(processes: Processes) -> None:
    proc = processes.start([sys.executable, "-m", "arcas", "fly"])
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "unknown command" in out


@pytest.mark.slow
@pytest.mark.parametrize("secure", [False, True], ids=["plain", "secure"])
def test_the_demo_calibrates_a_simulated_headset_and_streams_it_hazards(
    processes: Processes, tmp_path: Path, secure: bool
) -> None:
    """``arcas up``, and ``arcas up --secure DIR``: the same demo on a bus with mutual TLS and access
    control (every service with its own certificate, the view as ``operator``)."""
    import threading

    from arcas.certs import init

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    extra = []
    if secure:
        init(tmp_path / "certs", ["127.0.0.1"])
        extra = ["--secure", str(tmp_path / "certs")]
    fox_port, web_port = free_port(), free_port()
    launcher = processes.python(
        "-m", "arcas", "up", "--listen", endpoint, "--site", "demotest", "--state-dir", str(tmp_path),
        "--gateway-port", str(free_port()), "--foxglove-port", str(fox_port), "--web-port", str(web_port),
        "--view", "lines", *extra,
    )  # fmt: skip
    lines: list[str] = []

    def read() -> None:
        assert launcher.stdout is not None
        for line in launcher.stdout:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()

    def shown(text: str) -> bool:
        return any(text in line for line in list(lines))

    # The wearer walks, the calibration service finds its track among the others, then hazards flow.
    assert wait_until(lambda: shown("pedestrian: calibrated (rmse"), 90.0, interval_s=0.5), "".join(lines)
    assert wait_until(lambda: shown("hazards  ") and shown("TTC"), 40.0, interval_s=0.5), "".join(lines)
    assert shown("background: vlp16 ready")
    calibrated = next(line for line in lines if "pedestrian: calibrated (rmse" in line)
    rmse = float(calibrated.split("rmse ")[1].split(" m")[0])
    assert rmse < 0.15
    if secure:
        assert shown(f"on tls/{endpoint.removeprefix('tcp/')}")
    # The same demo in the web view (on a secure bus as the `web` identity: tracks, hazards, status, alive)
    assert shown(f"web view: open http://127.0.0.1:{web_port}/")

    def web_state() -> dict:
        import httpx2

        try:
            return httpx2.get(f"http://127.0.0.1:{web_port}/api/state", timeout=2.0).json()
        except httpx2.HTTPError:
            return {}

    def web_shows_it() -> bool:
        state = web_state()
        alive = {s["service"] for s in state.get("services", []) if s["alive"] and s["healthy"]}
        placed = [h for h in state.get("headsets", []) if h["id"] == "pedestrian" and h["placed"]]
        return bool(state.get("tracks")) and bool(placed) and {"tracker", "tcp_gateway", "web"} <= alive

    assert wait_until(web_shows_it, 20.0, interval_s=0.5), web_state()
    # The same demo in the Foxglove app: a client of its WebSocket protocol at the address printed
    assert shown(f"Foxglove: open ws://127.0.0.1:{fox_port}")
    with FoxgloveClient(f"ws://127.0.0.1:{fox_port}") as viewer:
        wanted = {"/arcas/scene", "/tf", "/arcas/vlp16/cloud", "/arcas/demotest/tracks", "/arcas/stats"}
        assert viewer.wait_for(lambda v: wanted <= set(v.topics()), 20.0), sorted(viewer.topics())
        viewer.subscribe(sorted(wanted))
        assert viewer.wait_for(lambda v: wanted - {"/tf"} <= set(v.received), 20.0), sorted(viewer.received)
        viewer.pump(2.5)  # /tf comes once a second
    entities = [e for _, m in viewer.received["/arcas/scene"] for e in m.get("entities", [])]
    headsets = [e for e in entities if e["id"] == "headset/pedestrian"]
    assert any(e["id"].startswith("track/") for e in entities) and headsets
    assert len(headsets[-1]["lines"][0]["points"]) > 10  # its view cone
    cloud = viewer.received["/arcas/vlp16/cloud"][-1][1]
    assert cloud["frame_id"] == "lidar/vlp16" and len(base64.b64decode(cloud["data"])) > 10_000 * 14
    frames = {t["child_frame_id"] for _, m in viewer.received.get("/tf", []) for t in m["transforms"]}
    assert {"lidar/vlp16", "headset/pedestrian"} <= frames  # the sensor's pose, the calibrated headset
    launcher.send_signal(signal.SIGINT)
    assert launcher.wait(20) == 0
    assert (tmp_path / "calibration").is_dir() and list((tmp_path / "calibration").glob("pedestrian__*.json"))


@pytest.mark.slow
def test_bench_e2e_times_every_stage_of_a_short_run(processes: Processes) -> None:
    proc = processes.python("-m", "arcas", "bench", "e2e", "--rate", "10", "--duration", "4", "--json")
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])
    assert result["revolutions_timed"] >= 20 and result["p50_ms"] > 0 and result["baseline_p50_ms"] > 0
    assert set(result["stages"]) == {"ingest", "detector", "tracker", "gateway_and_transport", "hazards"}
    stage, after_tracker = result["stages"]["hazards"], result["stages"]["gateway_and_transport"]
    assert 0 < stage["p50"] < after_tracker["p50"]  # the hazards stage is part of what follows the tracker
    assert result["p90_ms"] >= result["p50_ms"]


@pytest.mark.slow
def test_bench_e2e_times_the_pipeline_with_a_web_page_open_and_closed(processes: Processes) -> None:
    argv = ["-m", "arcas", "bench", "e2e", "--web", "--toggle", "1", "--duration", "6", "--json"]
    proc = processes.python(*argv)
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])
    assert result["web"]["page_messages"] > 10  # the page was sent the site and the wearer's view
    windows = result["toggled"]
    assert windows["viewer_on"]["revolutions"] >= 10 and windows["viewer_off"]["revolutions"] >= 10


def test_the_demo_token_reaches_the_simulator_by_environment_never_argv(tmp_path: Path) -> None:
    from arcas.launcher import build_parser, child_commands

    args = build_parser().parse_args(["--state-dir", str(tmp_path)])
    commands = {name: (argv, env) for name, argv, env in child_commands(args, tmp_path)}
    sim_argv, sim_env = commands["simulator"]
    token = sim_env["ARCAS_HEADSET_TOKEN"]
    assert token and token not in " ".join(sim_argv)  # argv is public in ps, and may not start with '-'
    gateway = commands["tcp_gateway"][1]
    tokens = json.loads(gateway["ARCAS_TCP_GATEWAY__TOKENS"])
    observer = tokens.pop("web")  # the web view watches wearers with a token of its own, also by environment
    assert set(tokens.values()) == {token} and observer != token
    assert commands["web"][1]["ARCAS_WEB__GATEWAY_TOKEN"] == observer and observer not in " ".join(
        commands["web"][0]
    )
    assert json.loads(gateway["ARCAS_TCP_GATEWAY__OBSERVERS"]) == ["web"]


def test_arcas_sim_takes_its_headset_token_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from arcas.sim import build_parser

    monkeypatch.setenv("ARCAS_HEADSET_TOKEN", "-starts-with-a-dash")
    assert build_parser().parse_args(["ped_scooter"]).headset_token == "-starts-with-a-dash"


def test_arcas_view_without_a_router_says_so_instead_of_waiting(processes: Processes) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    proc = processes.python(
        "-m", "arcas", "view", "--connect", endpoint, "--connect-timeout", "1", "--view", "lines"
    )
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 1 and "cannot open a Zenoh session" in out


def test_the_live_panel_reads_the_headset_log_and_skips_what_is_not_a_headset(tmp_path: Path) -> None:
    import time as clock

    from arcas.live_view import LiveView

    log = tmp_path / "headsets.jsonl"
    now = clock.time()
    records = [
        {"t": now, "trial_started": 1, "epoch": now},
        {"t": now, "headset": "pedestrian",
         "calibration": {"status": "calibrated", "rmse_m": 0.05, "ego_track_id": 3}},
        {"t": now, "headset": "pedestrian", "hazards": [
            {"id": 4, "class": "cyclist", "distance_m": 4.7, "ttc_s": 2.0, "ttc_other_s": 1.8, "risk": "high",
             "cue": "arrow", "side": "left"},
        ]},
    ]  # fmt: skip
    log.write_text("".join(json.dumps(r) + "\n" for r in records) + '{"t": 1, "head')  # a line being written
    panel = LiveView(None, "demo", ["tracker"], log)  # type: ignore[arg-type]  # the log alone: no bus needed
    panel._read_headset_log()
    assert set(panel.headsets) == {"pedestrian"}
    lines = panel.lines({"tracker"})
    assert "headset    pedestrian: calibrated (rmse 0.050 m, ego track 3)" in lines
    assert "  hazards  cyclist #4 4.7 m TTC 2.0 s arrow left (high risk)" in lines
    assert "paths      no paths service" in lines
    assert not any("?" in line for line in lines)
    paths = {"vehicle": 2, "cyclist": 0, "pedestrian": 1}
    panel.statuses["paths"] = {
        "state": {"paths": paths, "traces": {"vehicle": 9, "pedestrian": 4}, "open_tracks": 3}
    }
    assert "paths      2 vehicle, 1 pedestrian (from 13 finished tracks; 3 being followed)" in panel.lines(
        set()
    )


def test_up_refuses_to_start_on_a_taken_port_and_says_who_holds_it(tmp_path: Path) -> None:
    import socket
    import subprocess

    from arcas.loopback import free_port
    from tests.conftest import REPO

    holder = socket.create_server(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        done = subprocess.run(
            [
                *(
                    sys.executable,
                    "-m",
                    "arcas",
                    "up",
                    "--listen",
                    f"tcp/127.0.0.1:{port}",
                    "--view",
                    "lines",
                ),
                *("--gateway-port", str(free_port()), "--state-dir", str(tmp_path)),
                *("--foxglove-port", str(free_port())),
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        holder.close()
    assert done.returncode == 1
    assert f"tcp port {port} for the router is taken" in done.stderr and "--listen" in done.stderr
    if os.geteuid() == 0:  # the OS names the holder to root
        assert f"pid {os.getpid()}" in done.stderr


def test_the_top_level_help_names_every_command_and_service(capsys: pytest.CaptureFixture[str]) -> None:
    from arcas import cli

    assert cli.main(["--help"]) == 0
    shown = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert f"  {name.replace('_', '-')} " in shown
        assert cli.resolve(name) is not None  # and each resolves to a main
    assert all(service in shown for service in SERVICE_NAMES)
    assert cli.main(["--version"]) == 0 and capsys.readouterr().out.startswith("arcas ")


def test_the_old_detect_name_still_works_with_a_warning(capsys: pytest.CaptureFixture[str]) -> None:
    from arcas import cli

    assert cli.resolve("detect") is cli.resolve("detect-capture")
    assert "now 'detect-capture'" in capsys.readouterr().err


def test_the_readme_command_table_has_every_command_of_arcas_help_and_no_other() -> None:
    """The "Running" table of the README and `arcas --help` come from different places: they must agree."""
    import re

    from arcas import cli

    text = (REPO / "README.md").read_text()
    table = text.split("## Running", 1)[1].split("\n\n", 2)[1]  # the table after the heading
    named = set(re.findall(r"`arcas ([a-z][a-z_\-]*)", table))
    commands = {name.replace("_", "-") for name in cli.COMMANDS}
    assert commands <= named, f"missing from the README: {sorted(commands - named)}"
    assert all(cli.resolve(name) is not None for name in named), named  # no row names a command that is gone


def test_a_missing_optional_extra_is_one_line_naming_the_extra(tmp_path: Path) -> None:
    """motmetrics (the eval extra) hidden: arcas eval-tracking says which extra to install."""
    hidden = tmp_path / "motmetrics"
    hidden.mkdir()
    (hidden / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'motmetrics'\", name='motmetrics')\n"
    )
    done = subprocess.run(
        [sys.executable, "-m", "arcas", "eval-tracking", "--seeds", "1", "--duration", "1"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{REPO}"},
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip() == "arcas eval-tracking: needs motmetrics: pip install 'arcas[eval]'"
