"""Laser tables and firing times against the manuals' closed forms; the packet encoder against the layout."""

from __future__ import annotations

import numpy as np
import pytest

from shared.velodyne import DATA_PACKET_BYTES, MODELS, PACKET_DTYPE, ReturnModeByte
from shared.velodyne.encode import RotatingSensor, encode_packet
from shared.velodyne.tables import HDL32E, VLP16, VLP32C


def test_vlp16_firing_times_follow_the_manual() -> None:
    t = VLP16.firing_offsets_s(dual=False)
    # laser k of sequence s in block b fires at 110.592 b + 55.296 s + 2.304 k µs
    for b, s, k in [(0, 0, 0), (0, 0, 15), (0, 1, 0), (3, 1, 7), (11, 1, 15)]:
        assert t[b, 16 * s + k] == pytest.approx((110.592 * b + 55.296 * s + 2.304 * k) * 1e-6, abs=1e-12)
    dual = VLP16.firing_offsets_s(dual=True)
    np.testing.assert_allclose(dual[0], dual[1])  # a dual pair shares one firing
    assert dual[2, 0] == pytest.approx(110.592e-6)


def test_vlp32c_fires_pairs_and_hdl32e_fires_singly() -> None:
    t = VLP32C.firing_offsets_s(dual=False)
    assert (
        t[0, 0] == t[0, 1] == 0 and t[0, 2] == pytest.approx(2.304e-6) and t[1, 0] == pytest.approx(55.296e-6)
    )
    h = HDL32E.firing_offsets_s(dual=False)
    assert h[0, 31] == pytest.approx(31 * 1.152e-6) and h[1, 0] == pytest.approx(46.08e-6)


@pytest.mark.parametrize("model", list(MODELS.values()), ids=lambda m: m.name)
def test_rings_are_ordered_by_elevation(model) -> None:
    by_ring = np.asarray(model.elevation_deg)[np.argsort(model.ring_of_laser)]
    assert np.all(np.diff(by_ring) > 0)
    assert sorted(model.ring_of_laser) == list(range(model.num_lasers))


def test_real_time_packet_rates() -> None:
    assert 1 / VLP16.packet_period_s == pytest.approx(753.5, abs=0.1)  # 754 packets/s single, 1508 dual


def test_vlp16_manual_offsets_follow_the_beam_origin_law() -> None:
    # the manual's table is -R tan(elevation) with R about 41.9 mm, printed to 0.1 mm
    law = -0.0419 * np.tan(np.deg2rad(VLP16.elevation_deg))
    np.testing.assert_allclose(VLP16.vertical_offset_m, law, atol=0.00021)


def test_encoder_writes_the_documented_layout() -> None:
    az = np.arange(12) * 20 + 35900
    dist = np.arange(12 * 32, dtype=np.uint16).reshape(12, 32)
    payload = encode_packet(az, dist, np.full((12, 32), 7, np.uint8), 123_456_789, ReturnModeByte.DUAL, 0x22)
    assert len(payload) == DATA_PACKET_BYTES
    assert payload[0:2] == b"\xff\xee" and payload[1204] == 0x39 and payload[1205] == 0x22
    assert int.from_bytes(payload[1200:1204], "little") == 123_456_789
    raw = np.frombuffer(payload, PACKET_DTYPE)[0]
    np.testing.assert_array_equal(raw["blocks"]["azimuth"], az % 36000)
    np.testing.assert_array_equal(raw["blocks"]["channels"]["distance"], dist)


def test_rotating_sensor_turns_at_its_rpm() -> None:
    sensor = RotatingSensor(VLP16, rpm=600)
    assert sensor.packets_per_revolution == pytest.approx(75.35, abs=0.01)
    a0, a1 = sensor.block_azimuths_deg(0), sensor.block_azimuths_deg(1)
    assert a1[0] - a0[0] == pytest.approx(3600 * VLP16.packet_period_s)
