"""``arcas headset``: a reference headset that connects to a gateway like a Quest app would.

It walks a trajectory given in the site frame (a simulator scene's agent, or a built-in L-shaped
calibration walk), sends poses at 72 Hz in its own random SLAM frame (Unity convention on the wire),
lets the gateway calibrate it, and logs what it would show (boxes in view, arrows, TTC) with
timestamps. Examples:

  arcas headset --gateway 127.0.0.1:7800 --id hs1 --token secret --walk 2,3
  arcas headset --gateway 127.0.0.1:7800 --id hs1 --scene ped_scooter --agent pedestrian --seed 4
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from shared.schemas.headset import EYE_BELOW_TOP_M


def l_walk(at: tuple[float, float], start_s: float, speed: float = 1.3, height: float = 1.75):
    """A calibration walk: 6 m one way, a turn, 6 m the other way, back and forth, from ``at``."""
    corners = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 6.0]]) + np.asarray(at)
    legs = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    total = float(legs.sum())

    def where(t: float) -> tuple[np.ndarray, float]:
        s = ((t - start_s) * speed) % (2 * total)
        forward = s <= total
        s = s if forward else 2 * total - s
        leg = 0 if s <= legs[0] else 1
        s_in = s - (0 if leg == 0 else legs[0])
        direction = (corners[leg + 1] - corners[leg]) / legs[leg]
        xy = corners[leg] + direction * s_in
        heading = float(np.arctan2(direction[1], direction[0])) + (0.0 if forward else np.pi)
        return np.array([xy[0], xy[1], height - EYE_BELOW_TOP_M]), heading

    return where


def agent_walk(scene_name: str, agent_id: str, seed: int, epoch_s: float):
    from simulator.motion import trial
    from simulator.scene import load_scene

    scene = load_scene(scene_name)
    trajectories = {tr.agent.id: tr for tr in trial(scene, seed)}
    if agent_id not in trajectories:
        raise SystemExit(
            f"arcas headset: scene {scene.name} has no agent {agent_id!r} ({sorted(trajectories)})"
        )
    from simulator.headsets import eyes

    tr = trajectories[agent_id]
    return lambda t: eyes(tr, scene, t - epoch_s)


async def run(args: argparse.Namespace) -> int:
    from services.tcp_gateway.client import HeadsetClient, describe

    host, _, port = args.gateway.rpartition(":")
    start = time.time() if args.epoch is None else args.epoch
    if args.scene:
        trajectory = agent_walk(args.scene, args.agent, args.seed, start)
    else:
        x, y = (float(v) for v in args.walk.split(","))
        trajectory = l_walk((x, y), start)
    out = open(args.log, "a") if args.log else sys.stdout  # noqa: SIM115
    last_line = [""]

    def on_hazards(message: dict) -> None:
        line = describe(message)
        if args.json:
            out.write(json.dumps({"t": time.time(), "hazards": message["items"]}) + "\n")
        elif line != last_line[0]:
            out.write(f"{time.strftime('%H:%M:%S')} {args.id}: {line}\n")
            last_line[0] = line
        out.flush()

    client = HeadsetClient(
        args.id,
        trajectory,
        token=args.token,
        seed=args.seed,
        convention=args.convention,
        fov_deg=args.fov,
        group=args.group,
        primary=args.primary,
        on_hazards=on_hazards,
        keep_latency=False,
        ca_file=args.ca,
        pin_sha256=args.pin,
    )
    await client.connect(host or "127.0.0.1", int(port))
    last_status = None
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        while deadline is None or time.monotonic() < deadline:
            await asyncio.sleep(0.2)
            cal = client.stats.calibration
            status = None if cal is None else (cal["status"], round(cal["progress"], 1))
            if status != last_status and cal is not None:
                rmse = f" rmse {cal['rmse_m']:.3f} m" if cal.get("rmse_m") is not None else ""
                why = f" ({cal['failure_reason']})" if cal.get("failure_reason") else ""
                stamp = time.strftime("%H:%M:%S")
                out.write(
                    f"{stamp} {args.id}: calibration {cal['status']} {cal['progress']:.0%}{rmse}{why}\n"
                )
                last_status = status
            if client.stats.closed:
                err = client.stats.error
                out.write(f"{args.id}: connection closed{': ' + err['code'] if err else ''}\n")
                return 1
    finally:
        await client.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="arcas headset", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--gateway", default="127.0.0.1:7800", help="HOST:PORT of the tcp_gateway")
    parser.add_argument("--id", default="hs1", help="headset id (letters, digits, _ - .)")
    parser.add_argument("--token", default="", help="auth token the gateway has for this id")
    parser.add_argument(
        "--ca", type=Path, help="TLS: check the gateway against this CA (ca.pem of arcas certs init)"
    )
    parser.add_argument(
        "--pin", metavar="SHA256", help="TLS: accept only the gateway certificate with this SHA-256"
    )
    parser.add_argument("--scene", help="follow an agent of this simulator scene (shipped name or YAML)")
    parser.add_argument("--agent", default="pedestrian", help="the agent of --scene to follow")
    parser.add_argument("--seed", type=int, default=0, help="trial seed of --scene, and of the SLAM frame")
    parser.add_argument("--epoch", type=float, help="UNIX time the scene's t=0 is at (default: now)")
    parser.add_argument(
        "--walk", default="0,0", help="without --scene: an L-shaped walk from X,Y (site frame)"
    )
    parser.add_argument("--convention", choices=["unity", "rh_zup"], default="unity")
    parser.add_argument("--fov", type=float, default=106.0, help="horizontal field of view, degrees")
    parser.add_argument("--group", help="join this headset group")
    parser.add_argument("--primary", action="store_true", help="be the group's primary")
    parser.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    parser.add_argument("--log", help="append what it would show to this file instead of stdout")
    parser.add_argument("--json", action="store_true", help="one JSON line per hazards frame")
    args = parser.parse_args(argv)
    try:
        return asyncio.run(run(args))
    except KeyboardInterrupt:
        return 0
    except OSError as exc:
        sys.stderr.write(f"arcas headset: cannot reach the gateway at {args.gateway}: {exc}\n")
        return 1
