"""Long commands show a progress bar on a terminal, and nothing of it with --json or without a terminal."""

from __future__ import annotations

import fcntl
import os
import pty
import struct
import subprocess
import sys
import termios

from tests.conftest import REPO

# one trial of one scene, no paths learned and no hour of no_conflict: seconds, not minutes
COMMAND = [
    *(sys.executable, "-m", "arcas", "eval-ttc", "--trials", "1", "--scenes", "ped_scooter"),
    *("--no-paths", "--no-conflict-trials", "0"),
]


def _in_a_terminal(command: list[str]) -> str:
    """What ``command`` writes to a pseudo-terminal 100 columns wide (stdout and stderr both)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 100, 0, 0))
    proc = subprocess.Popen(command, stdout=slave, stderr=slave, stdin=subprocess.DEVNULL, cwd=REPO)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    assert proc.wait(120) == 0
    return out.decode(errors="replace")


def test_a_bar_on_a_terminal_and_none_with_json_or_a_pipe() -> None:
    shown = _in_a_terminal(COMMAND)
    assert "trials:" in shown and "3/3" in shown  # one scene, three conditions, one trial each
    assert "trials:" not in _in_a_terminal([*COMMAND, "--json"])
    piped = subprocess.run(COMMAND, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert piped.returncode == 0 and "trials:" not in piped.stderr + piped.stdout


def test_the_simulator_writing_a_file_shows_simulated_seconds(tmp_path) -> None:
    out = tmp_path / "cap.pcap"
    shown = _in_a_terminal(
        [sys.executable, "-m", "arcas", "sim", "ped_scooter", "--duration", "3", "--out", str(out)]
    )
    assert "simulated s:" in shown and out.stat().st_size > 0
