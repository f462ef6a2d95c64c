"""The compiled (numba) kernels actually run: numba is a declared dependency, and without
it every compiled-versus-oracle test would compare the numpy fallback with itself and
pass. Each public entry point is called, then its kernel must be a numba dispatcher that
has compiled a signature for the call."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from planner import braking, kernels, sparse, swarm_kernels
from planner.config import FlockConfig, MopsoConfig
from planner.runner import plan_tick, tick_snapshot
from planner.scenario import load_scenario
from planner.weights import FixedWeights, MopsoWeights

CFG = FlockConfig()


def _ran_compiled(kernel) -> bool:
    """True if ``kernel`` is a numba dispatcher that compiled at least one signature."""
    return hasattr(kernel, "signatures") and hasattr(kernel, "py_func") \
        and len(kernel.signatures) > 0


def test_numba_is_declared_and_installed():
    deps = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert any(d.split(">")[0].split("=")[0].strip() == "numba"
               for d in deps["project"]["dependencies"])
    assert kernels.HAVE_NUMBA, "numba is missing: pip install -e '.[test]' (it is required)"
    assert swarm_kernels.HAVE_NUMBA and braking.numba is not None


def _paper5():
    sc = load_scenario("paper-5")
    pos, vel = sc.initial_state(np.random.default_rng(0))
    return sc, pos, vel


def test_the_integration_kernels_are_compiled():
    rng = np.random.default_rng(1)
    p = rng.normal(0, 10, (4, 2))
    speed, yaw = np.full(4, 10.0), rng.uniform(-1, 1, 4)
    vt = rng.normal(5, 3, (4, 2))
    kernels.integrate_fast(p, speed, yaw, vt, CFG)
    assert _ran_compiled(kernels._rk4_compiled)
    kernels.integrate_candidates(p, speed, yaw, vt[:, None, :].repeat(3, axis=1), CFG)
    kernels.integrate_rows(p, speed, yaw, vt, np.full(4, 0.3), CFG)
    assert _ran_compiled(kernels._rk4_rows_compiled)
    out = kernels.integrate_schedule(p, speed, yaw, np.zeros(4), np.array([0.0]),
                                     vt[None], 0.5, CFG)
    assert out is not None and _ran_compiled(kernels._rk4_schedule_compiled)


def test_the_objective_kernels_are_compiled():
    sc, pos, vel = _paper5()
    snap = tick_snapshot(sc, 0.0, pos, vel, -1, CFG)[0]
    got = kernels.objectives_fast(snap, np.broadcast_to(vel[:, None], (5, 2, 2)), CFG)
    assert got is not None and got.shape == (5, 2, 2)
    assert _ran_compiled(kernels._objectives_compiled)


def test_the_sparse_law_kernels_are_compiled(monkeypatch):
    sc, pos, vel = _paper5()
    fl = CFG.replace(ts=sc.ts)

    def dense(*a, **k):
        raise AssertionError("plan_tick_sparse fell back to the dense tick")

    monkeypatch.setattr(sparse, "plan_tick", dense)
    sparse.plan_tick_sparse(sc, 0.0, pos, vel, -1, FixedWeights(), fl,
                            np.random.default_rng(0))
    assert _ran_compiled(sparse._law_pairs) and _ran_compiled(sparse._obj2_pairs)


def test_the_braking_kernels_are_compiled():
    pos = np.array([[0.0, 0.0], [6.0, 0.0]])
    vel = np.array([[5.0, 0.0], [-5.0, 0.0]])
    braking.brake_guard(pos, vel, vel.copy(), braking.BrakingConfig())
    assert _ran_compiled(braking._guard)
    braking.closing_limits_fast(np.array([6.0]), np.array([10.0]), braking.BrakingConfig())
    assert _ran_compiled(braking._limits)


@pytest.mark.parametrize("part", ["move", "evaluate", "update"])
def test_the_mopso_kernels_are_compiled(part):
    sc, pos, vel = _paper5()
    fl = CFG.replace(ts=sc.ts)
    plan_tick(sc, 0.0, pos, vel, -1, MopsoWeights(MopsoConfig(particles=4, generations=2)),
              fl, np.random.default_rng(0))
    assert _ran_compiled(getattr(swarm_kernels, part))
