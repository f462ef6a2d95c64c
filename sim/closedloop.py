"""The planner flying the simulator's airframes in process: no link, no delay, no load.

``python -m sim.closedloop --airframe arducopter --scenario paper-49`` plans every ts from
the simulator's true state (positions, velocities) with the planner of ``--planner`` and
hands each vehicle its setpoint (capped at V_max, as the bridge's guard does) for the
next ts of physics on the chosen airframe profile, through the bridge's braking guard
(``--no-braking``: without); it prints the closest pair and the
smallest obstacle clearance over every physics step. What it isolates: whether an
airframe's response alone keeps the flock apart (the bridge adds delay, loss and CPU
contention on top). ``--accel`` / ``--jerk`` set the shaped airframes' limits (m/s^2,
m/s^3) as the parameters would; the speed limit is V_max (what the bridge raises it to).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from planner.braking import BrakingConfig, brake_guard
from planner.config import FlockConfig
from planner.planners import make_planner
from planner.runner import plan_tick
from planner.scenario import load_scenario

from .config import SimConfig
from .physics import VEL
from .simulator import Simulator

__all__ = ["fly", "main"]


def fly(airframe: str, scenario: str = "paper-49", planner: str = "nn",
        model: str | None = None, accel: float | None = None, jerk: float | None = None,
        seed: int = 0, lead: float = 0.0, hover: bool = False,
        braking: BrakingConfig | None = None) -> dict[str, float]:
    """Fly ``scenario`` closed loop on ``airframe``; returns min_pair_m (the closest two
    vehicles, m, 2-D), min_pair_at_s and min_clearance_m (to an obstacle's surface, m).

    ``lead`` s: plan from positions carried that far along the velocity (the bridge's
    ``ControlConfig.shaped_lead``); ``hover``: start from the scenario's positions at rest
    (as after a takeoff) instead of its initial velocity; ``braking``: the braking guard
    (:mod:`planner.braking`) on each tick's targets, from the true positions and
    velocities (the lead is the plan's only)."""
    sc = load_scenario(scenario)
    cfg = FlockConfig().replace(ts=sc.ts)
    pos0, vel0 = sc.initial_state(np.random.default_rng(seed))
    if hover:
        vel0 = np.zeros_like(vel0)
    autopilot = "px4" if airframe == "px4" else "ardupilot"
    sim = Simulator(SimConfig(gcs=None, autopilot=autopilot, airframe_name=airframe,
                              positions=tuple(map(tuple, pos0)),
                              velocities=tuple(map(tuple, vel0)), airborne=True))
    f = sim.fleet
    f.vel_lim[:] = cfg.v_max
    if accel is not None:
        f.acc_lim[:] = accel
    if jerk is not None:
        f.jerk_lim[:] = jerk
    weights = make_planner(planner, model=model)
    rng = np.random.default_rng(seed)
    obs = np.asarray(sc.obstacles, dtype=float).reshape(-1, 3)
    per = round(sc.ts / f.airframe.dt)
    obstacle, best, best_t, clear = -1, np.inf, 0.0, np.inf
    for k in range(sc.steps):
        vel = f.velocity
        tick = plan_tick(sc, k * sc.ts, f.pos + vel * lead, vel, obstacle, weights, cfg, rng)
        obstacle = tick.obstacle
        v = tick.v_target
        s = np.hypot(v[:, 0], v[:, 1])
        v = v * np.minimum(1.0, cfg.v_max / np.maximum(s, 1e-9))[:, None]
        if braking is not None:  # as the bridge has it: V_max, one tick of ts
            v, _ = brake_guard(f.pos, vel, v, replace(braking, v_max=cfg.v_max, tick=sc.ts))
        f.v_cmd[:] = v
        f.motion[:] = VEL
        for _ in range(per):
            f.step()
            d = f.pos[:, None, :] - f.pos[None, :, :]
            dd = np.hypot(d[..., 0], d[..., 1])
            np.fill_diagonal(dd, np.inf)
            if dd.min() < best:
                best, best_t = float(dd.min()), (k * per + _ + 1) * f.airframe.dt
            if len(obs):
                c = np.hypot(f.pos[:, None, 0] - obs[None, :, 0],
                             f.pos[:, None, 1] - obs[None, :, 1]) - obs[None, :, 2]
                clear = min(clear, float(c.min()))
    return {"min_pair_m": best, "min_pair_at_s": best_t, "min_clearance_m": clear}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.closedloop",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--airframe", default="arducopter")
    ap.add_argument("--scenario", default="paper-49")
    ap.add_argument("--planner", default="nn")
    ap.add_argument("--model", default=None, help="network file (nn planner)")
    ap.add_argument("--accel", type=float, default=None, help="acceleration limit, m/s^2")
    ap.add_argument("--jerk", type=float, default=None, help="jerk limit, m/s^3")
    ap.add_argument("--lead", type=float, default=0.0, help="plan this far ahead, s")
    ap.add_argument("--hover", action="store_true", help="start at rest")
    ap.add_argument("--no-braking", action="store_true",
                    help="without the bridge's braking guard (planner/braking.py)")
    args = ap.parse_args(argv)
    r = fly(args.airframe, args.scenario, args.planner, args.model, args.accel, args.jerk,
            lead=args.lead, hover=args.hover,
            braking=None if args.no_braking else BrakingConfig())
    print(f"{args.airframe} {args.scenario} accel={args.accel} jerk={args.jerk} "
          f"lead={args.lead:g}{' from rest' if args.hover else ''}: closest pair "
          f"{r['min_pair_m']:.2f} m at {r['min_pair_at_s']:.1f} s, min obstacle clearance "
          f"{r['min_clearance_m']:.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
