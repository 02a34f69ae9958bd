"""Settings: defaults, then YAML, then ARCAS_<SERVICE>__ variables, then flags; bad ones are named."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic_settings import SettingsConfigDict

from services.tracker.settings import TrackerSettings
from shared.bus import zenoh_config
from shared.errors import ConfigError
from shared.service import ServiceSettings, load_settings


class DemoSettings(ServiceSettings):
    """A service for this test."""

    model_config = SettingsConfigDict(env_prefix="ARCAS_DEMO__")
    rate_hz: float = 10.0


@pytest.fixture
def yaml_file(tmp_path: Path) -> Path:
    path = tmp_path / "demo.yaml"
    path.write_text("bus:\n  site: fromyaml\n  connect: ['tcp/10.1.1.1:7447']\nrate_hz: 2.5\n")
    return path


def test_defaults() -> None:
    s = load_settings(DemoSettings, [], "demo")
    assert s.bus.site == "demo" and s.bus.connect == ["tcp/127.0.0.1:7447"] and s.rate_hz == 10.0


def test_yaml_then_env_then_cli(yaml_file: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    s = load_settings(DemoSettings, ["--config", str(yaml_file)], "demo")
    assert (s.bus.site, s.rate_hz, s.bus.connect) == ("fromyaml", 2.5, ["tcp/10.1.1.1:7447"])

    monkeypatch.setenv("ARCAS_DEMO__RATE_HZ", "4")
    monkeypatch.setenv("ARCAS_DEMO__BUS__CONNECT", '["tcp/10.2.2.2:7447"]')
    s = load_settings(DemoSettings, ["--config", str(yaml_file)], "demo")
    assert (s.bus.site, s.rate_hz, s.bus.connect) == ("fromyaml", 4.0, ["tcp/10.2.2.2:7447"])

    s = load_settings(
        DemoSettings,
        [
            "--config",
            str(yaml_file),
            "--rate-hz",
            "7",
            "--bus.site",
            "cli",
            "--bus.connect",
            "tcp/a:1",
            "--bus.connect",
            "tcp/b:2",
        ],
        "demo",
    )
    assert (s.bus.site, s.rate_hz, s.bus.connect) == ("cli", 7.0, ["tcp/a:1", "tcp/b:2"])


def test_old_snake_case_flags_still_work_for_a_release_and_say_so(capsys: pytest.CaptureFixture[str]) -> None:
    s = load_settings(DemoSettings, ["--rate_hz", "3", "--bus.connect_timeout_ms=250"], "demo")
    assert s.rate_hz == 3.0 and s.bus.connect_timeout_ms == 250
    err = capsys.readouterr().err
    assert "--rate_hz is deprecated, use --rate-hz" in err
    assert "--bus.connect_timeout_ms is deprecated, use --bus.connect-timeout-ms" in err
    load_settings(DemoSettings, ["--rate-hz", "3", "--bus.site", "a_site"], "demo")  # values keep theirs
    assert capsys.readouterr().err == ""


def test_env_prefix_is_per_service(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ARCAS_TRACKER__BUS__SITE", "junction7")
    monkeypatch.setenv("ARCAS_DEMO__BUS__SITE", "other")
    assert load_settings(TrackerSettings, [], "tracker").bus.site == "junction7"


def test_invalid_values_are_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="rate_hz"):
        load_settings(DemoSettings, ["--rate-hz", "fast"], "demo")
    bad = tmp_path / "bad.yaml"
    bad.write_text("bus:\n  mode: sideways\n")
    with pytest.raises(ConfigError, match=r"bus\.mode"):
        load_settings(DemoSettings, ["--config", str(bad)], "demo")
    with pytest.raises(ConfigError, match="unknown_field"):
        (tmp_path / "extra.yaml").write_text("unknown_field: 1\n")
        load_settings(DemoSettings, ["--config", str(tmp_path / "extra.yaml")], "demo")


def test_missing_settings_file_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(DemoSettings, ["--config", "/nonexistent/x.yaml"], "demo")


def test_zenoh_config_carries_reconnect_settings(tmp_path: Path) -> None:
    json5 = tmp_path / "z.json5"
    json5.write_text("{ // a comment\n  transport: { unicast: { max_links: 2 } } }\n")
    s = load_settings(
        DemoSettings, ["--bus.config-file", str(json5), "--bus.connect", "tcp/127.0.0.1:1"], "demo"
    )
    conf = zenoh_config(s.bus)
    assert conf.get_json("connect/timeout_ms") == "-1"
    assert conf.get_json("connect/exit_on_failure") == "false"
    assert '"period_max_ms":1000' in conf.get_json("connect/retry").replace(" ", "")
    assert conf.get_json("transport/unicast/max_links") == "2"  # from the JSON5 file
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("transport/shared_memory/enabled") == "true"  # left as Zenoh has it
    off = s.bus.model_copy(update={"shared_memory": False})
    assert zenoh_config(off).get_json("transport/shared_memory/enabled") == "false"


def test_broken_zenoh_config_file_is_a_config_error(tmp_path: Path) -> None:
    broken = tmp_path / "z.json5"
    broken.write_text("{ mode: ")
    s = load_settings(DemoSettings, ["--bus.config-file", str(broken)], "demo")
    with pytest.raises(ConfigError, match="not valid"):
        zenoh_config(s.bus)
