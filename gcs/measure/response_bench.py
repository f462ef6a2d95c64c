"""``python -m gcs.measure.response_bench [N]``: the tick's cost of the response models
(:mod:`gcs.control.response`) for N vehicles (default 49), in process; prints one JSON line. The
vehicles fly the shaped model with ArduCopter's corner rule (the arducopter airframe's
law) at ArduCopter's limits."""

from __future__ import annotations

import sys

import numpy as np

from planner import jsonline
from planner.config import FlockConfig
from planner.dynamics import speed_yaw_of

from ..control.response import CANDIDATES, ResponseModels
from ..control.response_flight import propagate_shaped

__all__ = ["bench"]


def bench(vehicles: int = 49, ticks: int = 120, seed: int = 0) -> dict[str, float]:
    """The tick's cost of the response models, in process: ``vehicles`` flying the shaped
    model (ArduCopter's limits, random setpoints every 0.5 s, samples 0.08 s before each
    tick), each tick the control loop's calls (the plan's prediction, the residual's,
    :meth:`ResponseModels.observe`). Returns per-tick ms: the median and mean of the
    plan's call (on the tick's critical path) and of the residual and identification
    (after the sends), and the residual's p99, m."""
    import time

    rng = np.random.default_rng(seed)
    cfg = FlockConfig()
    rm = ResponseModels()
    cmd_t: list[float] = []
    cmd_v: list[np.ndarray] = []
    slots = np.arange(vehicles)
    aps = ["ardupilot"] * vehicles
    lim = (np.full(vehicles, 0.2), np.full(vehicles, 2.5), np.full(vehicles, 5.0))
    p = rng.uniform(-200, 200, (vehicles, 2))
    v = np.tile([10.0, 0.0], (vehicles, 1))
    vd, ad = v.copy(), np.zeros_like(v)
    heading = np.zeros(vehicles)
    t, prev, plan, after, res = 0.0, None, [], [], []
    for k in range(ticks):
        tk = 0.5 * k
        times = np.array(cmd_t[-8:])
        targets = np.array(cmd_v[-8:]).reshape(len(times), vehicles, 2)
        s = tk - 0.08  # the truth to the sample's instant (the model's own vehicle)
        p, v, vd, ad = propagate_shaped(p, v, vd, ad, np.full(vehicles, t), times, targets,
                                        np.full(vehicles, s), *lim, cfg.v_max, 0.02,
                                        corner=np.ones(vehicles, dtype=bool))
        t = s
        start = np.full(vehicles, s)
        sp, yw = speed_yaw_of(v)
        c0 = time.perf_counter()
        rm.propagate(slots, aps, p, sp, yw, start, times, targets, tk + 0.05, cfg)
        c1 = time.perf_counter()
        if prev is not None:
            p0, v0, s0 = prev
            s0p, y0 = speed_yaw_of(v0)
            q, _, _ = rm.propagate(slots, aps, p0, s0p, y0, s0, times, targets, start, cfg)
            rm.observe(slots, aps, p0, v0, s0, v, start, times, targets, cfg.v_max)
            if k > 10:
                res.extend(np.hypot(*(q - p).T).tolist())
        c2 = time.perf_counter()
        if k > 2:  # the first ticks compile and settle
            plan.append(c1 - c0)
            after.append(c2 - c1)
        prev = (p.copy(), v.copy(), start)
        heading += rng.uniform(-0.5, 0.5, vehicles)
        cmd_t.append(tk)
        cmd_v.append(rng.uniform(6.0, 14.0, (vehicles, 1)) * np.c_[np.cos(heading),
                                                                    np.sin(heading)])
        p, v, vd, ad = propagate_shaped(p, v, vd, ad, np.full(vehicles, t), np.array(cmd_t),
                                        np.array(cmd_v), np.full(vehicles, tk), *lim,
                                        cfg.v_max, 0.02, corner=np.ones(vehicles, dtype=bool))
        t = tk
    return {"plan_ms_median": float(np.median(plan) * 1e3),
            "plan_ms_mean": float(np.mean(plan) * 1e3),
            "residual_and_identify_ms_median": float(np.median(after) * 1e3),
            "residual_and_identify_ms_mean": float(np.mean(after) * 1e3),
            "residual_m_p99": float(np.percentile(res, 99))}


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 49
    print(jsonline.dumps({"vehicles": n, "candidates": len(CANDIDATES), **bench(n)}))
