"""``flock-planner bench``: wall-clock of whole scenario runs beside the paper's TST, and
how one MOPSO tick grows with the number of UAVs and of particles."""

from __future__ import annotations

import argparse
import time

import numpy as np

from .config import FlockConfig, MopsoConfig
from .dynamics import speed_yaw_of
from .heading import desired_velocity, desired_yaw
from .kernels import HAVE_NUMBA, integrate_candidates
from .metrics import PAPER, summarise
from .mopso import optimise_flock
from .objectives import Snapshot, tracking_flags
from .planners import make_planner
from .runner import run
from .scenario import load_scenario

__all__ = ["bench", "TARGETS", "grid_snapshot", "time_tick"]

TARGETS = {("paper-5", "mopso"): 10.0, ("paper-49", "mopso"): 120.0,
           ("paper-5", "nn"): 0.5, ("paper-49", "nn"): 2.0}


def grid_snapshot(n: int, cfg: FlockConfig) -> Snapshot:
    """A square-ish grid of ``n`` UAVs at D_d spacing flying V^e, delta = 0 (for timing)."""
    side = int(np.ceil(np.sqrt(n)))
    idx = np.arange(n)
    pos = np.stack([idx // side, idx % side], axis=1) * cfg.d_d
    rng = np.random.default_rng(0)
    pos = pos + rng.normal(0, 0.5, pos.shape)
    vel = np.asarray(cfg.v_e) + rng.normal(0, 0.5, pos.shape)
    speed, yaw = speed_yaw_of(vel)
    delta = desired_yaw(pos, 0.3, float("inf"))
    efv = desired_velocity(delta, cfg)
    return Snapshot(pos, vel, speed, yaw, delta, efv, tracking_flags(efv, False, cfg))


def time_tick(n: int, particles: int, cfg: FlockConfig, repeat: int = 3) -> float:
    """Median seconds of one MOPSO tick (M_G = 58) for ``n`` UAVs."""
    snap = grid_snapshot(n, cfg)
    mcfg = MopsoConfig(particles=particles)
    times = []
    for r in range(repeat):
        start = time.perf_counter()
        optimise_flock(snap, cfg, mcfg, np.random.default_rng(r))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _warm(cfg: FlockConfig) -> float:
    start = time.perf_counter()
    integrate_candidates(np.zeros((1, 2)), np.full(1, 10.0), np.zeros(1), np.zeros((1, 1, 2)),
                         cfg)
    return time.perf_counter() - start


def bench(args: argparse.Namespace) -> int:
    """Print our TST (wall clock) and CPU time beside the paper's for each scenario and
    planner; the run is single-threaded, so CPU time is what a quiet machine's wall clock
    would show when other jobs share this one."""

    cfg = FlockConfig()
    print(f"numba kernel: {'yes' if HAVE_NUMBA else 'no (numpy fallback)'}; "
          f"kernel load/compile {_warm(cfg):.2f} s (not counted below)")
    print(f"{'scenario':10} {'planner':8} {'TST ours s':>11} {'CPU s':>7} {'paper s':>10} "
          f"{'target s':>9} {'speed-up':>9} {'CTOHA':>7} {'CTOYA':>7} {'min d m':>8} "
          f"{'clear m':>8}")
    for name in args.scenario:
        scen = load_scenario(name)
        for pname in args.planner:
            planner = make_planner(pname, model=args.model)
            cpu = time.process_time()
            result = run(scen, planner, cfg.replace(ts=scen.ts),
                         np.random.default_rng(args.seed))
            cpu = time.process_time() - cpu
            m = summarise(result, cfg)
            paper = PAPER.get((scen.name, pname), (None, None, None))[2]
            target = TARGETS.get((scen.name, pname))
            ps = f"{paper:10.1f}" if paper else f"{'-':>10}"
            ts = f"{target:9.1f}" if target else f"{'-':>9}"
            sp = f"{paper / m.tst:8.0f}x" if paper else f"{'-':>9}"
            print(f"{scen.name:10} {pname:8} {m.tst:11.2f} {cpu:7.2f} {ps} {ts} {sp} "
                  f"{m.ctoha:7.1f} {m.ctoya:7.1f} {m.min_distance:8.2f} {m.min_clearance:8.2f}",
                  flush=True)
    if args.scaling:
        print("\none MOPSO tick (58 generations), median of 3:")
        print(f"{'N':>4} {'particles':>9} {'tick ms':>9} {'us per UAV-particle-gen':>24}")
        for n, npart in ((5, 20), (10, 20), (20, 20), (49, 20), (98, 20),
                         (49, 10), (49, 40), (49, 80)):
            t = time_tick(n, npart, cfg)
            print(f"{n:4d} {npart:9d} {t * 1e3:9.1f} {t / (n * npart * 58) * 1e6:24.2f}",
                  flush=True)
    return 0
