"""The real Velodyne captures beside the checkout (../shared/testdata/velodyne) and small readers for them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SHARED_TESTDATA

VELODYNE = SHARED_TESTDATA / "velodyne"

# capture -> the model it was recorded with (the product-id-0x21 file is a VLP-16)
CAPTURES = {
    "vlp16_einride_strongest.pcap": "VLP-16",
    "vlp16_rustlidar_example.pcap": "VLP-16",
    "vlp16_rustlidar_productid21.pcap": "VLP-16",
    "vlp16_nebula_dual.pcap": "VLP-16",
    "hdl32e_rustlidar_example.pcap": "HDL-32E",
    "vlp32c_nebula_strongest.pcap": "VLP-32C",
}


def capture(name: str) -> Path:
    path = VELODYNE / name
    if not path.is_file():
        pytest.fail(f"{path} is missing: the shared test data must sit beside the checkout")
    return path


def read_pcd(path: Path) -> np.ndarray:
    """A binary PCD v0.7 file as a structured array."""
    head, _, body = path.read_bytes().partition(b"DATA binary\n")
    header = dict(
        line.split(" ", 1) for line in head.decode().splitlines() if line and not line.startswith("#")
    )
    kinds = {"F": "<f", "U": "<u", "I": "<i"}
    dtype = np.dtype(
        [
            (name, kinds[t] + size)
            for name, size, t in zip(
                header["FIELDS"].split(), header["SIZE"].split(), header["TYPE"].split(), strict=True
            )
        ]
    )
    return np.frombuffer(body, dtype, count=int(header["POINTS"]))
