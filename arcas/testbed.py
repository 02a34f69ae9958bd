"""Two edge boxes on one machine: network namespaces joined by an emulated link.

Box A and box B are Linux network namespaces (each with its own loopback, so both run a router on
127.0.0.1:7447), joined by a point-to-point link 10.77.0.1 <-> 10.77.0.2. The link is two TUN devices,
one in each namespace, and a forwarder process between them that delays every IP packet by
``delay_ms`` ± ``jitter_ms`` (normal, per direction, order kept) and drops ``loss`` of them at random:
what ``tc netem`` does, in user space, because the kernels here have no netem. The kernel's TCP sees
real delay and real loss. SIGUSR1 cuts the link (every packet dropped, as a pulled cable: silence, no
error), SIGUSR2 heals it.

Needs root (namespaces, /dev/net/tun). All traffic stays inside the namespaces made here.
"""

from __future__ import annotations

import ctypes
import fcntl
import heapq
import os
import random
import select
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

ADDRESS = {"a": "10.77.0.1", "b": "10.77.0.2"}
TUN_DEVICE = "arcas-link"
_TUNSETIFF = 0x400454CA
_IFF_TUN, _IFF_NO_PI = 0x0001, 0x1000
_CLONE_NEWNET = 0x40000000


def why_not_available() -> str | None:
    """None when two boxes can be made here, else the reason."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed"
    if not Path("/dev/net/tun").exists():
        return "/dev/net/tun is missing"
    probe = f"arcas-probe-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


def _open_tun_in(namespace: str) -> int:
    """A TUN device's file descriptor, the device made in ``namespace`` (setns on a helper thread:
    a thread's network namespace is its own)."""
    result: dict[str, int | BaseException] = {}

    def target() -> None:
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            with open(f"/run/netns/{namespace}") as ns:
                if libc.setns(ns.fileno(), _CLONE_NEWNET) != 0:
                    raise OSError(ctypes.get_errno(), f"setns {namespace}")
            fd = os.open("/dev/net/tun", os.O_RDWR)
            fcntl.ioctl(fd, _TUNSETIFF, struct.pack("16sH", TUN_DEVICE.encode(), _IFF_TUN | _IFF_NO_PI))
            result["fd"] = fd
        except BaseException as exc:  # handed to the caller
            result["error"] = exc

    thread = threading.Thread(target=target)
    thread.start()
    thread.join()
    if "error" in result:
        raise result["error"]  # type: ignore[misc]
    fd = result["fd"]
    assert isinstance(fd, int)
    return fd


@dataclass
class LinkStats:
    forwarded: int = 0
    lost: int = 0
    cut: int = 0


def forward(a: int, b: int, delay_s: float, jitter_s: float, loss: float, seed: int = 0) -> None:
    """The link, until SIGTERM: packets read from each TUN are written to the other, late or never."""
    rng = random.Random(seed)
    state = {"cut": False, "stop": False}
    signal.signal(signal.SIGUSR1, lambda *_: state.update(cut=True))
    signal.signal(signal.SIGUSR2, lambda *_: state.update(cut=False))
    signal.signal(signal.SIGTERM, lambda *_: state.update(stop=True))
    other = {a: b, b: a}
    last_due = {a: 0.0, b: 0.0}  # per direction: netem-like delay, but in order (no reordering)
    queue: list[tuple[float, int, int, bytes]] = []
    stats = LinkStats()
    order = 0
    while not state["stop"]:
        timeout = max(0.0, queue[0][0] - time.monotonic()) if queue else 0.2
        try:
            ready, _, _ = select.select([a, b], [], [], timeout)
        except InterruptedError:
            continue
        now = time.monotonic()
        for fd in ready:
            packet = os.read(fd, 65536)
            if state["cut"]:
                stats.cut += 1
                continue
            if rng.random() < loss:
                stats.lost += 1
                continue
            due = max(last_due[fd], now + max(0.0, rng.gauss(delay_s, jitter_s)))
            last_due[fd] = due
            order += 1
            heapq.heappush(queue, (due, order, other[fd], packet))
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, _, fd, packet = heapq.heappop(queue)
            if state["cut"]:  # a cut also loses what was on the wire
                continue
            try:
                os.write(fd, packet)
                stats.forwarded += 1
            except OSError:  # the far device is not up (yet): the packet is lost, as on a wire
                stats.lost += 1
    sys.stderr.write(f"link: forwarded {stats.forwarded}, lost {stats.lost}, cut {stats.cut}\n")


@dataclass
class TwoBoxes:
    """Namespaces ``arcas-a-<pid>`` and ``arcas-b-<pid>`` and the link; ``close`` removes them."""

    delay_ms: float = 5.0
    jitter_ms: float = 1.0
    loss: float = 0.01
    names: dict[str, str] = field(default_factory=dict)
    link: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> TwoBoxes:
        tag = os.getpid()
        self.names = {"a": f"arcas-a-{tag}", "b": f"arcas-b-{tag}"}
        try:
            for name in self.names.values():
                _ip("netns", "add", name)
                _ip("netns", "exec", name, "ip", "link", "set", "lo", "up")
            self.link = subprocess.Popen(
                [
                    *(sys.executable, "-m", "arcas.testbed", "link", self.names["a"], self.names["b"]),
                    *(str(self.delay_ms / 1e3), str(self.jitter_ms / 1e3), str(self.loss)),
                ],
                stderr=subprocess.PIPE,
            )
            deadline = time.monotonic() + 10
            while not self._device_up("b"):
                if time.monotonic() > deadline or self.link.poll() is not None:
                    raise RuntimeError(f"the link did not come up: {self._link_error()}")
                time.sleep(0.05)
            for box, peer in (("a", "b"), ("b", "a")):
                ns = self.names[box]
                _ip(
                    "netns",
                    "exec",
                    ns,
                    "ip",
                    "addr",
                    "add",
                    ADDRESS[box],
                    "peer",
                    ADDRESS[peer],
                    "dev",
                    TUN_DEVICE,
                )
                _ip("netns", "exec", ns, "ip", "link", "set", TUN_DEVICE, "up")
        except BaseException:
            self.close()
            raise
        return self

    def _device_up(self, box: str) -> bool:
        done = subprocess.run(
            ["ip", "netns", "exec", self.names[box], "ip", "link", "show", TUN_DEVICE], capture_output=True
        )
        return done.returncode == 0

    def _link_error(self) -> str:
        if self.link is None or self.link.poll() is None or self.link.stderr is None:
            return ""
        return self.link.stderr.read().decode(errors="replace").strip()

    def command(self, box: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside ``box``."""
        return ["ip", "netns", "exec", self.names[box], *argv]

    def cut(self) -> None:
        assert self.link is not None
        self.link.send_signal(signal.SIGUSR1)

    def heal(self) -> None:
        assert self.link is not None
        self.link.send_signal(signal.SIGUSR2)

    def close(self) -> None:
        if self.link is not None and self.link.poll() is None:
            self.link.terminate()
            try:
                self.link.wait(5)
            except subprocess.TimeoutExpired:
                self.link.kill()
                self.link.wait()
        if self.link is not None and self.link.stderr is not None:
            self.link.stderr.close()
        for name in self.names.values():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) == 6 and args[0] == "link":
        _, ns_a, ns_b, delay, jitter, loss = args
        forward(_open_tun_in(ns_a), _open_tun_in(ns_b), float(delay), float(jitter), float(loss))
        return 0
    sys.stderr.write("usage: python -m arcas.testbed link NS_A NS_B DELAY_S JITTER_S LOSS\n")
    return 2


if __name__ == "__main__":
    sys.exit(main())
