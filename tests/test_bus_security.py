"""The secure bus: mutual TLS to the router, and per-service permissions by certificate common name."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from arcas.acl import access_control
from arcas.certs import init
from arcas.launcher import wait_for_port
from shared.bus import BusSettings, Inbox, open_bus
from shared.bus.settings import secure
from shared.errors import BusError
from shared.schemas import TrackList, decode
from shared.topics import Topics
from tests.conftest import REPO, Processes, free_port, wait_until

SITE = "sec"


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("certs")
    init(directory, ["127.0.0.1"])
    return directory


@pytest.fixture
def router(processes: Processes, certs: Path) -> str:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    processes.python("-m", "arcas", "router", "--secure", str(certs), "--listen", endpoint, "--site", SITE)
    assert wait_for_port(endpoint, 20.0)
    return endpoint


def as_(who: str, endpoint: str, certs: Path) -> BusSettings:
    return BusSettings(
        site=SITE,
        connect=[endpoint],
        connect_timeout_ms=3000,
        exit_on_connect_failure=True,
        **secure(certs, who),
    )


def test_the_shipped_secure_router_config_is_the_access_control_table() -> None:
    text = (REPO / "config" / "zenoh-router-secure.json5").read_text()
    body = json.loads("\n".join(line for line in text.splitlines() if not line.startswith("//")))
    assert body["access_control"] == access_control()
    assert body["access_control"]["default_permission"] == "deny"


def test_no_certificate_or_one_from_another_ca_opens_no_session(
    router: str, certs: Path, tmp_path: Path
) -> None:
    other = tmp_path / "other"
    init(other, ["127.0.0.1"])
    only_ca = tmp_path / "only-ca.json5"  # trusts the site CA, shows no certificate of its own
    only_ca.write_text(
        json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}}}})
    )
    refused = [
        BusSettings(site=SITE, connect=[router], connect_timeout_ms=2000, exit_on_connect_failure=True),
        BusSettings(
            site=SITE,
            connect=[router],
            connect_timeout_ms=2000,
            exit_on_connect_failure=True,
            config_file=only_ca,
        ),
        as_("tracker", router, other),
    ]
    for settings in refused:
        with pytest.raises(BusError), open_bus(settings):
            pass
    with open_bus(as_("tracker", router, certs)):  # the site's own certificate does
        pass


def test_a_service_puts_only_its_outputs_and_the_operator_only_reads(router: str, certs: Path) -> None:
    topics = Topics(SITE)
    operator_inbox, stage_inbox = Inbox(), Inbox()

    def tracks(source: str) -> TrackList:
        return TrackList(stamp_s=time.time(), frame_id="site", tracks=[], sensors=[source])

    with (
        open_bus(as_("operator", router, certs)) as operator,
        open_bus(as_("hazards", router, certs)) as stage,
        open_bus(as_("tracker", router, certs)) as tracker,
        open_bus(as_("detector", router, certs)) as detector,
        open_bus(as_("operator", router, certs)) as operator_tool,  # another tool, trying to write
    ):
        operator.subscribe(topics.tracks(), operator_inbox, depth=100)
        stage.subscribe(topics.tracks(), stage_inbox, depth=100)  # the hazards stage reads tracks
        time.sleep(0.5)
        senders = {
            "tracker": tracker.publisher(topics.tracks(), TrackList),
            "detector": detector.publisher(topics.tracks(), TrackList),  # not its output
            "operator": operator_tool.publisher(topics.tracks(), TrackList),  # reads, never writes
        }
        time.sleep(0.5)
        for _ in range(5):
            for who, publisher in senders.items():
                publisher.put(tracks(who))
            time.sleep(0.05)
        time.sleep(0.5)

        def sources(inbox: Inbox) -> list[str]:
            out = []
            while (sample := inbox.get(0.1)) is not None:
                out += decode(sample.payload, TrackList).sensors
            return out

        assert sources(stage_inbox) == ["tracker"] * 5
        assert sources(operator_inbox) == ["tracker"] * 5


def test_status_and_liveliness_work_on_the_secure_bus(processes: Processes, router: str, certs: Path) -> None:
    tls = [
        arg
        for field, path in secure(certs, "tracker").items()
        for arg in (f"--bus.{field.replace('_', '-')}", str(path))
    ]
    service = processes.python(
        "-m", "services.tracker", "--bus.site", SITE, "--bus.connect", router, "--instance", "s0", *tls
    )

    def status() -> dict:
        proc = processes.python(
            "-m", "arcas", "status", "--secure", str(certs), "--connect", router, "--site", SITE, "--json"
        )
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0, out
        return json.loads(out.strip().splitlines()[-1])

    def tracker_seen() -> bool:
        rows = {r["service"]: r for r in status()["services"]}
        return "tracker" in rows and rows["tracker"]["alive"] and rows["tracker"]["uptime_s"] is not None

    assert wait_until(tracker_seen, 30.0, interval_s=1.0)
    service.send_signal(signal.SIGTERM)
    assert service.wait(10) == 0
