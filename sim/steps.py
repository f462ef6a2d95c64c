"""Step responses of the airframe profiles beside ArduCopter's (``python -m sim.steps``).

:func:`replay` flies the reference's command sequence (``sim/reference/
arducopter-guided-velocity-steps.csv``: SET_POSITION_TARGET_LOCAL_NED velocity setpoints,
type_mask 3527, every 0.1 s) on one simulated vehicle, in process (the autopilot's own
message handler, the fleet's physics at 50 Hz), airborne at 20 m in GUIDED / OFFBOARD, and
samples its velocity at the reference's sample times. :func:`step_figures` reduces a
response to the figures docs/sim.md tabulates.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from .config import SimConfig
from .simulator import Simulator
from .typemask import VELOCITY_MASK

__all__ = ["REFERENCE", "Reference", "load_reference", "replay", "step_figures", "main"]

REFERENCE = Path(__file__).with_name("reference") / "arducopter-guided-velocity-steps.csv"
"""The ArduCopter SITL measurement (see sim/reference/README.md)."""
_PERIOD = 0.1
"""Setpoint period of the reference, s."""


@dataclass(frozen=True)
class Reference:
    """A velocity-step measurement."""

    t: np.ndarray
    """(K,) sample times, s from the first command."""
    cmd: np.ndarray
    """(K, 2) the setpoint in force at each sample, m/s North/East."""
    vel: np.ndarray
    """(K, 2) the measured velocity, m/s North/East."""

    def segments(self) -> list[tuple[float, float]]:
        """(start, end) s of each constant-command segment; a command is taken to change
        just after the last sample labelled with the previous one."""
        change = np.flatnonzero(np.any(np.diff(self.cmd, axis=0) != 0, axis=1))
        starts = [0.0] + [float(self.t[i]) for i in change]
        return list(zip(starts, starts[1:] + [float(self.t[-1]) + 1e-9], strict=True))


def load_reference(path: Path = REFERENCE) -> Reference:
    """Read a reference CSV (columns t_s, cmd_vn, cmd_ve, vn, ve, ...)."""
    d = np.genfromtxt(path, delimiter=",", names=True)
    return Reference(np.asarray(d["t_s"], float), np.c_[d["cmd_vn"], d["cmd_ve"]],
                     np.c_[d["vn"], d["ve"]])


def _command_at(ref: Reference, t: float) -> np.ndarray:
    """The setpoint the reference's ground station sent at ``t`` s (the one labelling the
    first sample after ``t``)."""
    i = int(np.searchsorted(ref.t, t + 1e-9, side="left"))
    return ref.cmd[min(i, len(ref.t) - 1)]


def replay(airframe: str, ref: Reference | None = None, autopilot: str | None = None
           ) -> np.ndarray:
    """Fly ``ref``'s commands on ``airframe``; returns the (K, 2) velocity, m/s, at ``ref.t``.

    ``autopilot`` defaults to the airframe's own (ardupilot for ``ideal``).
    """
    ref = ref or load_reference()
    autopilot = autopilot or ("px4" if airframe == "px4" else "ardupilot")
    sim = Simulator(SimConfig(count=1, gcs=None, autopilot=autopilot, airframe_name=airframe,
                              airborne=True, airborne_alt=20.0, velocities=((0.0, 0.0),)))
    vehicle = sim.vehicles[0]
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    dt = sim.cfg.airframe.dt
    every = round(_PERIOD / dt)
    times, vels = [], []
    for k in range(int(round((float(ref.t[-1]) + 0.2) / dt)) + 1):
        if k % every == 0:
            vn, ve = _command_at(ref, k * dt)
            msg = M.MAVLink_set_position_target_local_ned_message(
                0, vehicle.sysid, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, 0, 0, 0,
                float(vn), float(ve), 0, 0, 0, 0, 0, 0)
            msg.pack(mav)
            vehicle.handle(msg, None)
        sim.step()
        times.append(sim.t)
        vels.append(sim.fleet.velocity[0].copy())
    tt, vv = np.asarray(times), np.asarray(vels)
    return np.c_[np.interp(ref.t, tt, vv[:, 0]), np.interp(ref.t, tt, vv[:, 1])]


def step_figures(ref: Reference, vel: np.ndarray) -> dict[str, float]:
    """Figures of a response ``vel`` (K, 2) m/s to ``ref``'s sequence: speed 0.5, 2, 4 and
    6 s into the 0 -> 10 m/s step; the 90-degree turn's duration (until within 0.5 m/s of
    the new setpoint) and lowest speed; the mean speed over the last 5 s of the 15 m/s
    command; the velocity error's RMS and max over the whole sequence (m/s; against the
    reference's own velocity, 0 for the reference itself)."""
    segs = ref.segments()
    speed = np.hypot(vel[:, 0], vel[:, 1])

    def at(t: float) -> float:
        return float(np.interp(t, ref.t, speed))

    step0 = segs[1][0]
    out = {f"speed_{s:g}s": at(step0 + s) for s in (0.5, 2.0, 4.0, 6.0)}
    t0, t1 = segs[2]
    turn = (ref.t >= t0) & (ref.t < t1)
    err = np.hypot(*(vel[turn] - ref.cmd[turn][-1]).T)
    settled = np.flatnonzero(err < 0.5)
    out["turn_s"] = float(ref.t[turn][settled[0]] - t0) if len(settled) else float("nan")
    out["turn_min_speed"] = float(speed[turn].min())
    p0, p1 = segs[3]
    plateau = (ref.t >= p1 - 5.0) & (ref.t < p1)
    out["plateau_15"] = float(speed[plateau].mean())
    e = np.hypot(*(vel - ref.vel).T)
    out["rms_err"] = float(np.sqrt(np.mean(e ** 2)))
    out["max_err"] = float(e.max())
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the step-response table of every profile beside the reference."""
    ap = argparse.ArgumentParser(prog="python -m sim.steps", description=__doc__.split("\n")[0])
    ap.add_argument("--airframe", action="append", default=None,
                    help="profile(s) to replay (default: ideal, arducopter, px4)")
    args = ap.parse_args(argv)
    ref = load_reference()
    rows = [("reference (ArduCopter SITL)", step_figures(ref, ref.vel))]
    for name in args.airframe or ["ideal", "arducopter", "px4"]:
        rows.append((name, step_figures(ref, replay(name, ref))))
    keys = list(rows[0][1])
    print("| airframe | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for name, fig in rows:
        print(f"| {name} | " + " | ".join(f"{fig[k]:.2f}" for k in keys) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
