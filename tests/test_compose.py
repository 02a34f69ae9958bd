"""docker-compose.yml stays valid and in step with the code (no Docker engine needed)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from arcas.cli import resolve
from services import SERVICE_NAMES
from tests.conftest import REPO

COMPOSE = REPO / "docker-compose.yml"


def _compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_file_validates_with_docker_compose() -> None:
    tool = shutil.which("docker-compose")
    if tool is None:
        if os.environ.get("CI"):
            pytest.fail("docker-compose must be installed in CI (.ci/run installs Debian's package)")
        pytest.skip("docker-compose is not installed here (apt-get install docker-compose)")
    result = subprocess.run(
        [tool, "-f", str(COMPOSE), "config", "-q"], capture_output=True, text=True, cwd=REPO
    )
    assert result.returncode == 0, result.stderr


def test_every_service_has_a_container_whose_command_exists() -> None:
    services = _compose()["services"]
    assert set(SERVICE_NAMES) <= set(services)
    for name in SERVICE_NAMES:
        command = services[name]["command"]
        assert command[0] == "arcas", name
        assert resolve(command[1]) is not None, f"{name}: `arcas {command[1]}` is not a command"
        env = services[name]["environment"]
        prefix = f"ARCAS_{name.upper()}__"
        assert all(key.startswith(prefix) for key in env), f"{name}: environment must use {prefix}"
        assert "tcp/router:7447" in env[f"{prefix}BUS__CONNECT"]


def test_router_uses_the_official_image_and_the_same_config_as_arcas_router() -> None:
    from arcas.paths import ROUTER_CONFIG

    router = _compose()["services"]["router"]
    assert router["image"].startswith("eclipse/zenoh:")
    mounted = [Path(v.split(":")[0]) for v in router["volumes"]]
    assert (REPO / mounted[0]).resolve() == ROUTER_CONFIG.resolve()
    config_in_container = router["volumes"][0].split(":")[1]
    assert router["command"] == ["-c", config_in_container]


def test_every_mounted_path_and_dockerfile_copy_exists() -> None:
    compose = _compose()
    named = set(compose.get("volumes") or {})
    for name, service in compose["services"].items():
        for volume in service.get("volumes", []):
            host = volume.split(":")[0]
            if host in named:
                continue
            assert (REPO / host).exists(), f"{name} mounts {host}, which does not exist"
    for line in (REPO / "Dockerfile").read_text().splitlines():
        match = re.match(r"COPY (.+) \S+$", line)
        if match:
            for source in match.group(1).split():
                assert (REPO / source).exists(), f"Dockerfile copies {source}, which does not exist"


def test_published_ports() -> None:
    services = _compose()["services"]
    assert "7447:7447/tcp" in services["router"]["ports"]
    assert "2368:2368/udp" in services["lidar_ingest"]["ports"]


def _default(value: str) -> str:
    """A compose value with its ${VAR:-default} interpolations resolved to the defaults."""
    return re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", value)


def test_the_demo_runs_as_under_arcas_up() -> None:
    """The simulator sends to lidar_ingest's port and connects its wearers with a token the gateway has."""
    from arcas.sim import build_parser as sim_parser
    from arcas.view import build_parser as view_parser
    from services.lidar_ingest.settings import SensorSettings
    from services.tcp_gateway.settings import TcpGatewaySettings
    from simulator.scene import load_scene

    services = _compose()["services"]
    command = services["simulator"]["command"]
    assert command[:2] == ["arcas", "sim"]
    args = sim_parser().parse_args(command[2:])
    host, _, port = args.udp.rpartition(":")
    assert host == "lidar_ingest" and int(port) == int(SensorSettings().source.rpartition(":")[2])
    host, _, port = args.headsets.rpartition(":")
    assert host == "tcp_gateway" and int(port) == TcpGatewaySettings.model_fields["port"].default
    assert args.loop and args.headset_log is not None

    token = _default(services["simulator"]["environment"]["ARCAS_HEADSET_TOKEN"])
    tokens = json.loads(_default(services["tcp_gateway"]["environment"]["ARCAS_TCP_GATEWAY__TOKENS"]))
    wearers = {a.id for a in load_scene(args.scene).agents if a.wears_headset}
    assert wearers and all(tokens.get(w) == token for w in wearers)

    view = services["view"]["command"]
    assert view[:2] == ["arcas", "view"]
    view_args = view_parser().parse_args(view[2:])
    assert view_args.connect == ["tcp/router:7447"] and view_args.headset_log == args.headset_log
    state = "/var/lib/arcas"
    assert str(args.headset_log).startswith(state)
    calibration = services["calibration"]["environment"]["ARCAS_CALIBRATION__STATE_DIR"]
    assert calibration.startswith(state)
    for name in ("simulator", "view", "calibration"):
        assert any(v.endswith(f":{state}") for v in services[name]["volumes"]), name


SECURE = REPO / "docker-compose.secure.yml"


def test_the_secure_override_validates_and_gives_every_service_its_own_certificate() -> None:
    tool = shutil.which("docker-compose")
    if tool is not None:
        result = subprocess.run(
            [tool, "-f", str(COMPOSE), "-f", str(SECURE), "config", "-q"],
            capture_output=True,
            text=True,
            cwd=REPO,
        )
        assert result.returncode == 0, result.stderr
    elif os.environ.get("CI"):
        pytest.fail("docker-compose must be installed in CI (.ci/run installs Debian's package)")
    secure = yaml.safe_load(SECURE.read_text())
    services = secure["services"]
    for name in SERVICE_NAMES:
        env = services[name]["environment"]
        prefix = f"ARCAS_{name.upper()}__BUS__"
        assert "tls/router:7447" in env[f"{prefix}CONNECT"], name
        assert env[f"{prefix}TLS_CERT"] == f"/run/secrets/{name}.pem", name  # its own identity, no other
        assert set(services[name]["secrets"]) == {"ca.pem", f"{name}.pem", f"{name}.key"}, name
    assert set(services["view"]["secrets"]) == {"ca.pem", "operator.pem", "operator.key"}
    router = services["router"]
    assert "/etc/arcas/zenoh-router-secure.json5" in router["command"]
    assert (REPO / router["volumes"][0].split(":")[0]).is_file()
    assert all(entry["file"].startswith("./certs/") for entry in secure["secrets"].values())
