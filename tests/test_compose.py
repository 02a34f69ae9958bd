"""docker-compose.yml stays valid and in step with the code (no Docker engine needed)."""

from __future__ import annotations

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
    for name, service in _compose()["services"].items():
        for volume in service.get("volumes", []):
            host = volume.split(":")[0]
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
