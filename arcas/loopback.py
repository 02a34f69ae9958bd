"""Loopback plumbing for the benchmarks, the TTC experiment and the tests: free ports, in-process Zenoh."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

import zenoh

LOWEST_PORT = 10_000
EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")


def _ephemeral_low() -> int:
    """The first port the kernel hands to outgoing connections (Linux; 32768 elsewhere)."""
    try:
        return int(EPHEMERAL_RANGE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32_768


def free_ports(n: int, kind: int = socket.SOCK_STREAM) -> int:
    """The first of ``n`` consecutive free loopback ports (TCP by default; ``socket.SOCK_DGRAM`` for UDP),
    below the kernel's ephemeral range: a port from that range (what binding port 0 gives) can be taken
    by any outgoing connection between being chosen here and being bound by the process it is for — with
    a dozen services connecting to a router at once, a block of metrics ports sometimes was."""
    high = _ephemeral_low() - n
    if high <= LOWEST_PORT:
        raise OSError(f"no room for {n} ports below the ephemeral range ({high + n})")
    for _ in range(1000):
        base = random.randrange(LOWEST_PORT, high)
        sockets = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, kind)
                sockets.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in sockets:
                s.close()
    raise OSError(f"no {n} consecutive free ports found below {high + n}")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free loopback port (TCP by default; ``socket.SOCK_DGRAM`` for UDP), outside the ephemeral range."""
    return free_ports(1, kind)


def zenoh_config(mode: Literal["router", "client"], endpoint: str) -> zenoh.Config:
    """A router listening on ``endpoint``, or a client connecting to it; no multicast scouting."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    conf.insert_json5(key, json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def stop_processes(procs: Iterable[subprocess.Popen[bytes]], timeout_s: float = 10.0) -> None:
    """SIGTERM to each process still running, then each waited for; one that outlives ``timeout_s`` is
    killed with its process group (each was started in a session of its own)."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
