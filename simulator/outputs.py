"""Where simulated packets go: a pcap file (Ethernet/IPv4/UDP, as on the wire) or UDP at real time."""

from __future__ import annotations

import queue
import socket
import threading
import time
from pathlib import Path

import dpkt

SENSOR_IP = "192.168.1.201"  # a Velodyne's factory address
DATA_PORT = 2368


class PcapWriter:
    """Frames each payload as the sensor sends it: from SENSOR_IP:2368 to broadcast:2368."""

    def __init__(self, path: Path, sensor_ip: str = SENSOR_IP) -> None:
        self._file = path.open("wb")
        self._writer = dpkt.pcap.Writer(self._file, snaplen=65535, linktype=dpkt.pcap.DLT_EN10MB)
        self._src = socket.inet_aton(sensor_ip)
        self._dst = socket.inet_aton("255.255.255.255")
        self.packets = 0

    def write(self, payload: bytes, stamp_s: float, source_ip: str | None = None) -> None:
        """``source_ip``: another sensor than this writer's (a capture of two sensors)."""
        udp = dpkt.udp.UDP(sport=DATA_PORT, dport=DATA_PORT, data=payload)
        udp.ulen = len(udp)
        src = socket.inet_aton(source_ip) if source_ip else self._src
        ip = dpkt.ip.IP(src=src, dst=self._dst, p=dpkt.ip.IP_PROTO_UDP, ttl=64, data=udp)
        ip.len = len(ip)
        frame = dpkt.ethernet.Ethernet(
            src=b"\x60\x76\x88\x00\x00\x01", dst=b"\xff" * 6, type=dpkt.ethernet.ETH_TYPE_IP, data=ip
        )
        self._writer.writepkt(bytes(frame), ts=stamp_s)
        self.packets += 1

    def close(self) -> None:
        self._writer.close()


class UdpSender:
    """Sends payloads to host:port when their firing time comes (real time).

    A thread does the sending from a bounded queue, so ray casting the next chunk runs ahead of the
    wire instead of delaying the packets that are due; a full queue makes the producer wait.
    """

    def __init__(self, host: str, port: int, lead_packets: int = 4000) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Resolved once: sendto with a name (`lidar_ingest` under compose) would look it up per packet.
        self.address = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][:2]
        self.packets = 0
        self._queue: queue.Queue[tuple[bytes, float] | None] = queue.Queue(maxsize=lead_packets)
        self._thread = threading.Thread(target=self._send, name="sim-udp", daemon=True)
        self._thread.start()

    def write(self, payload: bytes, stamp_s: float) -> None:
        self._queue.put((payload, stamp_s))

    def _send(self) -> None:
        while (item := self._queue.get()) is not None:
            payload, stamp_s = item
            ahead = stamp_s - time.time()
            if ahead > 0.0005:
                time.sleep(ahead)
            self.sock.sendto(payload, self.address)
            self.packets += 1

    def close(self) -> None:
        """Send what is queued, then stop."""
        self._queue.put(None)
        self._thread.join()
        self.sock.close()


class Pacer:
    """Holds each packet until its firing time: put first among sinks to make the others real time."""

    def write(self, payload: bytes, stamp_s: float) -> None:
        ahead = stamp_s - time.time()
        if ahead > 0.0005:
            time.sleep(ahead)

    def close(self) -> None:
        pass
