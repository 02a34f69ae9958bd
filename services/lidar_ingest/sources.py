"""Where Velodyne datagrams come from: live UDP, or pcap / pcapng replay.

Every source yields ``Datagram``s and reports format-level trouble (truncated capture records,
non-UDP frames) through ``on_reject(reason)``, so the pipeline counts it like any bad packet.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import dpkt

from shared.errors import ConfigError
from shared.velodyne import DATA_PACKET_BYTES

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux: kernel drop counter as ancillary data
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
DEFAULT_DATA_PORT = 2368

Reject = Callable[[str], None]


@dataclass(frozen=True)
class Datagram:
    payload: bytes
    recv_s: float  # receive time (live) or capture time (replay), UNIX seconds
    source_ip: str | None = None
    dst_port: int | None = None


@dataclass(frozen=True)
class SourceUrl:
    kind: str  # "udp", "pcap" or "bus"
    host: str = "0.0.0.0"
    port: int = DEFAULT_DATA_PORT
    path: Path | None = None


def parse_source(url: str) -> SourceUrl:
    """``udp://[HOST][:PORT]``, ``pcap://PATH`` (pcap and pcapng alike) or ``bus://`` (the sensor's own
    packet batches on the bus: a recording replayed, ``arcas replay --keys 'arcas/*/lidar/*/packets'``)."""
    if url == "bus://":
        return SourceUrl("bus")
    parsed = urlparse(url)
    if parsed.scheme == "udp":
        try:
            port = parsed.port or DEFAULT_DATA_PORT
        except ValueError:
            raise ConfigError(f"LiDAR source {url!r}: the port is not a number") from None
        return SourceUrl("udp", parsed.hostname or "0.0.0.0", port)
    if parsed.scheme in ("pcap", "file"):
        path = Path(parsed.netloc + parsed.path) if parsed.netloc else Path(parsed.path)
        if not path.is_file():
            raise ConfigError(f"LiDAR source {url!r}: capture file {path} does not exist")
        if parse_qs(parsed.query):
            raise ConfigError(f"LiDAR source {url!r}: set replay options as settings, not in the URL")
        return SourceUrl("pcap", path=path)
    raise ConfigError(f"LiDAR source {url!r} must be udp://HOST:PORT, pcap://PATH or bus://")


# ---- capture files -------------------------------------------------------------------------------


def _udp_of_frame(frame: bytes, datalink: int) -> tuple[bytes, str | None, int | None] | None:
    """The UDP payload of one captured frame, or None if the frame is not UDP over IPv4/IPv6."""
    if datalink == dpkt.pcap.DLT_EN10MB:
        packet = dpkt.ethernet.Ethernet(frame).data
    elif datalink == dpkt.pcap.DLT_LINUX_SLL:
        packet = dpkt.sll.SLL(frame).data
    elif datalink in (dpkt.pcap.DLT_RAW, 101, 228, 229):
        version = frame[0] >> 4 if frame else 0
        packet = dpkt.ip.IP(frame) if version == 4 else dpkt.ip6.IP6(frame)
    else:
        raise ValueError(f"unsupported link type {datalink}")
    if not isinstance(packet, dpkt.ip.IP | dpkt.ip6.IP6) or not isinstance(packet.data, dpkt.udp.UDP):
        return None
    src = (
        socket.inet_ntoa(packet.src)
        if isinstance(packet, dpkt.ip.IP)
        else socket.inet_ntop(socket.AF_INET6, packet.src)
    )
    udp = packet.data
    payload = bytes(udp.data)
    if len(payload) != udp.ulen - 8:  # frame cut short by the capture's snap length
        raise dpkt.NeedData("UDP payload shorter than its header says")
    return payload, src, udp.dport


def read_capture(path: Path, on_reject: Reject) -> Iterator[Datagram]:
    """Every UDP datagram of a pcap or pcapng file, in file order."""
    with path.open("rb") as f:
        magic = f.read(4)
        f.seek(0)
        try:
            reader = dpkt.pcapng.Reader(f) if magic == b"\x0a\x0d\x0d\x0a" else dpkt.pcap.Reader(f)
        except (ValueError, dpkt.dpkt.UnpackError) as exc:
            raise ConfigError(f"{path} is not a pcap or pcapng capture: {exc}") from None
        datalink = reader.datalink()
        records = iter(reader)
        while True:
            try:
                stamp, frame = next(records)
            except StopIteration:
                return
            except (dpkt.dpkt.NeedData, dpkt.dpkt.UnpackError, struct.error, ValueError):
                on_reject("truncated_capture_record")  # the rest of the file cannot be framed
                return
            try:
                udp = _udp_of_frame(bytes(frame), datalink)
            except (dpkt.dpkt.NeedData, dpkt.dpkt.UnpackError, struct.error, IndexError):
                on_reject("truncated_capture_record")
                continue
            except ValueError as exc:
                raise ConfigError(f"{path}: {exc}") from None
            if udp is None:
                on_reject("not_udp")
                continue
            yield Datagram(udp[0], float(stamp), udp[1], udp[2])


# ---- live UDP ------------------------------------------------------------------------------------


@dataclass
class UdpStats:
    rcvbuf_bytes: int = 0
    kernel_drops: int = 0


class UdpSource:
    """Datagrams from a bound UDP socket; the true length of each is known even past 1206 bytes."""

    def __init__(
        self, host: str, port: int, rcvbuf_bytes: int = 8 * 1024 * 1024, sensor_ip: str | None = None
    ):
        self.sensor_ip = sensor_ip
        self.stats = UdpStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:  # past net.core.rmem_max when allowed (CAP_NET_ADMIN); a stall then loses nothing for longer
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, rcvbuf_bytes)
        except OSError:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        self.stats.rcvbuf_bytes = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self._drops_supported = True
        except OSError:
            self._drops_supported = False
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"cannot listen for LiDAR packets on udp://{host}:{port}: {exc}") from None
        self.address = self.sock.getsockname()
        self.sock.settimeout(0.1)
        self._buffer = bytearray(MAX_DATAGRAM)
        self._view = memoryview(self._buffer)

    def receive(self, on_reject: Reject) -> Datagram | None:
        """One datagram, or None after the socket's 0.1 s timeout."""
        try:
            nbytes, ancillary, flags, address = self.sock.recvmsg_into(
                [self._view], socket.CMSG_SPACE(4), socket.MSG_TRUNC
            )
        except TimeoutError:
            return None
        now = time.time()
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(data) >= 4:
                self.stats.kernel_drops = struct.unpack("=I", data[:4])[0]
        if self.sensor_ip is not None and address[0] != self.sensor_ip:
            on_reject("foreign_source")
            return None
        if nbytes > MAX_DATAGRAM or flags & socket.MSG_TRUNC:
            on_reject("wrong_size")
            return None
        return Datagram(bytes(self._view[:nbytes]), now, address[0], self.address[1])

    def close(self) -> None:
        self.sock.close()

    @property
    def drops_supported(self) -> bool:
        return self._drops_supported


# ---- replay --------------------------------------------------------------------------------------


def replay(
    path: Path,
    on_reject: Reject,
    *,
    speed: float = 1.0,
    capture_time: bool = False,
    now: Callable[[], float] = time.time,
    sleep: Callable[[float], bool] | None = None,
    source_ip: str | None = None,
    dst_port: int | None = None,
    one_source: bool = False,
) -> Iterator[tuple[bytes, float]]:
    """(payload, stamp) of every datagram of a capture, paced by the packets' own device clocks;
    with ``source_ip`` / ``dst_port``, of that sensor's datagrams only (a capture may hold several).
    ``one_source`` without a ``source_ip``: the sensor of the first data packet, the others' datagrams
    refused as ``foreign_source`` (two sensors mixed into one revolution make nonsense of both).

    Data packets are stamped from their device time (unwrapped across hours), shifted so the first
    one lands on now (or, with ``capture_time``, on its file time); other datagrams carry the last data
    stamp. With ``speed`` > 0 each is released once ``(stamp − first stamp) / speed`` has elapsed; 0
    releases them as fast as they are read. ``sleep(seconds)`` returns True to stop early.
    """
    from services.lidar_ingest.clock import ReplayClock

    sleep = sleep or _plain_sleep
    started = now()
    clock: ReplayClock | None = None
    last_stamp = started
    for datagram in read_capture(path, on_reject):
        if one_source and source_ip is None and len(datagram.payload) == DATA_PACKET_BYTES:
            source_ip = datagram.source_ip
        if (source_ip is not None and datagram.source_ip != source_ip) or (
            dst_port is not None and datagram.dst_port != dst_port
        ):
            if one_source:
                on_reject("foreign_source")
            continue
        payload = datagram.payload
        if len(payload) == DATA_PACKET_BYTES:
            if clock is None:
                clock = ReplayClock(datagram.recv_s if capture_time else started)
            last_stamp = clock.stamp(int.from_bytes(payload[1200:1204], "little"))
            if speed > 0:
                ahead = started + (last_stamp - clock.start_s) / speed - now()
                if ahead > 0.002 and sleep(ahead):
                    return
        yield payload, last_stamp


def _plain_sleep(seconds: float) -> bool:
    time.sleep(seconds)
    return False
