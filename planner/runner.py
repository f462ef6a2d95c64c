"""The closed loop of Algorithm 1 without MAVLink, and the per-tick plan the bridge reuses.

Each tick (every ts s of mission time): the scenario's phase gives dcore (scheduled, or by
the obstacle model of eq 10) and C_delta; eq 8 gives delta and efv; the weight planner gives
W; eqs 3-7 give v*; all UAVs then move together over ts (Jacobi update) by eqs 1-2.
:func:`plan_tick` is that tick for one snapshot, pure: the bridge calls it with the fleet's
measured state; :func:`run` loops it over the dynamics and records the time series.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .config import FlockConfig
from .control import velocity_target
from .dynamics import snap, speed_yaw_of, velocity_of
from .heading import avoidance_heading, desired_velocity, desired_yaw
from .kernels import integrate_fast
from .objectives import Snapshot, candidate_objectives, tracking_flags
from .scenario import Scenario
from .weights import WeightPlanner

__all__ = ["Tick", "plan_tick", "tick_snapshot", "RunResult", "run"]


@dataclass(frozen=True)
class Tick:
    """One tick's plan. v_target (N, 2) m/s; weights (N, N); delta (N,) rad; efv (N, 2);
    obj1, obj2 (N,) of the chosen weights; dcore rad; c_delta m; obstacle: index of the
    current obstacle or -1 (carry it to the next tick)."""

    v_target: np.ndarray
    weights: np.ndarray
    delta: np.ndarray
    efv: np.ndarray
    obj1: np.ndarray
    obj2: np.ndarray
    dcore: float
    c_delta: float
    obstacle: int


def guidance(scenario: Scenario, t: float, positions: np.ndarray, obstacle: int,
             cfg: FlockConfig) -> tuple[float, float, int]:
    """(dcore rad, C_delta m, current obstacle) at mission time ``t`` (eqs 10, 16, 22-25)."""
    phase = scenario.phase_at(t)
    if phase.mode == "avoid":
        dcore, obstacle = avoidance_heading(positions, scenario.obstacles, obstacle, cfg)
        return dcore, phase.c_delta_avoiding if obstacle >= 0 else phase.c_delta, obstacle
    return phase.dcore(t), phase.c_delta, -1


def plan_tick(scenario: Scenario, t: float, positions: np.ndarray, velocities: np.ndarray,
              obstacle: int, planner: WeightPlanner, cfg: FlockConfig,
              rng: np.random.Generator, speed: np.ndarray | None = None,
              yaw: np.ndarray | None = None) -> Tick:
    """Plan one tick from positions (N, 2) m and velocities (N, 2) m/s.

    ``speed``/``yaw`` (N,) may be given to avoid a round trip through ``velocities``.
    """
    snap_, dcore, c_delta, obstacle = tick_snapshot(scenario, t, positions, velocities,
                                                    obstacle, cfg, speed, yaw)
    weights = planner.weights(snap_, cfg, rng)
    v_target = velocity_target(snap_.positions, snap_.velocities, snap_.efv, weights, cfg)
    objs = candidate_objectives(snap_, cfg)(weights[:, None, :])[:, 0, :]
    return Tick(v_target, weights, snap_.delta, snap_.efv, objs[:, 0], objs[:, 1], dcore,
                c_delta, obstacle)


def tick_snapshot(scenario: Scenario, t: float, positions: np.ndarray,
                  velocities: np.ndarray, obstacle: int, cfg: FlockConfig,
                  speed: np.ndarray | None = None, yaw: np.ndarray | None = None
                  ) -> tuple[Snapshot, float, float, int]:
    """What a tick plans from: the :class:`Snapshot` at mission time ``t`` (guidance, eq 8's
    desired yaw, eq 7's efv, obj1's tracking flags), dcore rad, C_delta m and the current
    obstacle index (-1: none)."""
    positions = np.asarray(positions, dtype=float)
    velocities = np.asarray(velocities, dtype=float)
    if speed is None or yaw is None:
        speed, yaw = speed_yaw_of(velocities)
    dcore, c_delta, obstacle = guidance(scenario, t, positions, obstacle, cfg)
    delta = desired_yaw(positions, dcore, c_delta)
    efv = desired_velocity(delta, cfg)
    snap_ = Snapshot(positions, velocities, speed, yaw, delta, efv,
                     tracking_flags(efv, obstacle >= 0, cfg))
    return snap_, dcore, c_delta, obstacle


@dataclass(frozen=True)
class RunResult:
    """Time series of a run. K ticks, K+1 sampled states at t = 0, ts, ..., K ts.

    t (K+1,) s; positions (K+1, N, 2) m; velocities (K+1, N, 2) m/s; speed, yaw, delta
    (K+1, N); dcore (K+1,); v_target (K, N, 2); weights (K, N, N); obj1, obj2 (K, N);
    obstacle (K+1,) current obstacle index; obstacles (M, 3); wall_time s; meta dict.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    speed: np.ndarray
    yaw: np.ndarray
    delta: np.ndarray
    dcore: np.ndarray
    v_target: np.ndarray
    weights: np.ndarray
    obj1: np.ndarray
    obj2: np.ndarray
    obstacle: np.ndarray
    obstacles: np.ndarray
    wall_time: float
    meta: dict


def run(scenario: Scenario, planner: WeightPlanner, cfg: FlockConfig, rng: np.random.Generator,
        *, progress: Callable[[int, int], None] | None = None,
        initial: tuple[np.ndarray, np.ndarray] | None = None) -> RunResult:
    """Fly ``scenario`` with ``planner`` from its initial state (or ``initial``)."""
    started = time.perf_counter()
    cfg = cfg.replace(ts=scenario.ts) if cfg.ts != scenario.ts else cfg
    pos, vel = initial if initial is not None else scenario.initial_state(rng)
    speed, yaw = speed_yaw_of(vel)
    k, n = scenario.steps, len(pos)
    out = {name: np.zeros((k + 1,) + shape) for name, shape in (
        ("positions", (n, 2)), ("speed", (n,)), ("yaw", (n,)), ("delta", (n,)), ("dcore", ()))}
    out.update({name: np.zeros((k,) + shape) for name, shape in (
        ("v_target", (n, 2)), ("weights", (n, n)), ("obj1", (n,)), ("obj2", (n,)))})
    obstacle_track = np.full(k + 1, -1)
    obstacle = -1
    for step_i in range(k + 1):
        t = step_i * scenario.ts
        out["positions"][step_i], out["speed"][step_i], out["yaw"][step_i] = pos, speed, yaw
        if step_i == k:  # the final state: record its desired yaw, plan nothing
            dcore, c_delta, obstacle = guidance(scenario, min(t, scenario.t_max), pos,
                                                obstacle, cfg)
            out["delta"][k], out["dcore"][k] = desired_yaw(pos, dcore, c_delta), dcore
            obstacle_track[k] = obstacle
            break
        tick = plan_tick(scenario, t, pos, velocity_of(speed, yaw), obstacle, planner, cfg, rng,
                         speed, yaw)
        obstacle = tick.obstacle
        out["delta"][step_i], out["dcore"][step_i] = tick.delta, tick.dcore
        obstacle_track[step_i] = obstacle
        out["v_target"][step_i], out["weights"][step_i] = tick.v_target, tick.weights
        out["obj1"][step_i], out["obj2"][step_i] = tick.obj1, tick.obj2
        pos, speed, yaw = integrate_fast(pos, speed, yaw, tick.v_target, cfg)
        speed, yaw = snap(speed, yaw, tick.delta, cfg)
        if progress is not None:
            progress(step_i + 1, k)
    wall = time.perf_counter() - started
    return RunResult(t=np.arange(k + 1) * scenario.ts, velocities=velocity_of(out["speed"],
                     out["yaw"]), obstacle=obstacle_track, obstacles=scenario.obstacles,
                     wall_time=wall, meta={"scenario": scenario.name, "planner": planner.name,
                                           "n": n, "ts": scenario.ts, "t_max": scenario.t_max,
                                           "substeps": cfg.substeps, "integrator": "rk4",
                                           "separation": [cfg.c_s, cfg.d_s]},
                     **out)


