"""Bursty loss (``--loss P --loss-burst B``): a two-state Gilbert-Elliott channel each way.

Expectations from the chain itself: the bad state drops every datagram, the good state
none; p(bad->good) = 1 / B per datagram gives bursts of mean B datagrams (geometric), and
p(good->bad) = p(bad->good) * P / (1 - P) puts a stationary share P of the time in the bad
state. Tolerances are about five standard errors of a fixed-seed sequence (worked in each
test), so a seed that happens to pass is not what the test rests on.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from sim.errors import SimConfigError
from sim.faults import FaultConfig, Faults


def bursts(fates: list[bool]) -> list[int]:
    """Lengths of the runs of lost datagrams in ``fates``."""
    runs, n = [], 0
    for lost in fates:
        if lost:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return runs


def lockstep(cfg: FaultConfig, per_step: int, steps: int, inbound: bool = True,
             order=None) -> list[list[bool]]:
    """Fates of ``per_step`` datagrams in each of ``steps`` lockstep steps; ``order(k)``
    permutes the datagrams of step ``k`` (their fates are returned in datagram order)."""
    step = [0]
    f = Faults(cfg)
    f.use_steps(lambda: step[0])
    out = []
    for k in range(steps):
        step[0] = k
        idx = list(range(per_step)) if order is None else order(k)
        fates = [False] * per_step
        for j in idx:
            fates[j] = f.drop(b"datagram %d of step %d" % (j, k), inbound=inbound)
        out.append(fates)
    return out


def test_wall_clock_chain_has_the_loss_rate_and_mean_burst():
    # N = 200000 datagrams, P = 0.2, B = 8: about N P / B = 5000 bursts; a geometric burst
    # has sd sqrt(1 - 1/B) B = 7.5, so the mean burst's standard error is 7.5 / sqrt(5000)
    # = 0.11. The loss rate's: sqrt(P (1 - P) / N * (1 + l) / (1 - l)) with the chain's
    # l = 1 - 1/B - P / (1 - P) / B = 0.84375: 0.0031.
    f = Faults(FaultConfig(loss=0.2, loss_burst=8.0, seed=11))
    fates = [f.drop(b"x") for _ in range(200_000)]
    assert abs(sum(fates) / len(fates) - 0.2) < 0.015
    assert abs(np.mean(bursts(fates)) - 8.0) < 0.5
    assert f.dropped == sum(fates)


def test_lockstep_channel_has_the_loss_rate_and_mean_burst():
    # 4 datagrams a step: r = 4, a burst of B = 8 datagrams is 2 steps, p(bad->good) = 0.5
    # and p(good->bad) = 0.125 per step. 50000 steps = 200000 datagrams, ~5000 bursts of
    # mean 8 (sd sqrt(0.5) / 0.5 * 4 = 5.7 datagrams: standard error 0.08); the loss
    # rate's standard error sqrt(0.16 / 50000 * 1.375 / 0.625) = 0.0027.
    fates = [x for s in lockstep(FaultConfig(loss=0.2, loss_burst=8.0, seed=3), 4, 50_000)
             for x in s]
    assert abs(sum(fates) / len(fates) - 0.2) < 0.015
    assert abs(np.mean(bursts(fates)) - 8.0) < 0.5


def test_lockstep_burst_shorter_than_a_step_keeps_the_loss_rate():
    # 20 datagrams a step, B = 8: p(bad->good) = 20 / 8 > 1, so both probabilities are
    # scaled by 1 / 2.5: p(bad->good) = 1, p(good->bad) = 0.25. A burst is one whole step
    # (20 datagrams) and the stationary loss is 0.25 / 1.25 = 0.2 still. 20000 steps:
    # standard error sqrt(0.16 / 20000 * 0.75 / 1.25) = 0.0022.
    per_step = lockstep(FaultConfig(loss=0.2, loss_burst=8.0, seed=5), 20, 20_000)
    assert all(len(set(s)) == 1 for s in per_step)  # a step's datagrams share the state
    fates = [x for s in per_step for x in s]
    assert abs(sum(fates) / len(fates) - 0.2) < 0.012
    lost_steps = [s[0] for s in per_step]
    assert set(bursts(lost_steps)) == {1}  # never two bad steps in a row


def test_burst_one_is_the_independent_loss_unchanged():
    # wall clock: one uniform draw per datagram from the seeded generator, lost below P
    expected = list(np.random.default_rng(5).random(5000) < 0.3)
    for cfg in (FaultConfig(loss=0.3, seed=5), FaultConfig(loss=0.3, loss_burst=1.0, seed=5)):
        f = Faults(cfg)
        assert [f.drop(b"x") for _ in range(5000)] == expected
    # lockstep: the keyed per-packet hash, the same with and without the flag
    a = lockstep(FaultConfig(loss=0.3, seed=5), 3, 2000)
    assert a == lockstep(FaultConfig(loss=0.3, loss_burst=1.0, seed=5), 3, 2000)
    assert any(len(set(s)) == 2 for s in a)  # independent: a step's fates can differ


def test_lockstep_bursts_are_deterministic_and_order_free():
    cfg = FaultConfig(loss=0.2, loss_burst=6.0, seed=9)
    a = lockstep(cfg, 5, 3000)
    assert a == lockstep(cfg, 5, 3000)  # same seed: same fates
    rng = np.random.default_rng(1)
    shuffled = lockstep(cfg, 5, 3000, order=lambda k: list(rng.permutation(5)))
    assert shuffled == a  # the order of packets in a step has no say
    other = lockstep(FaultConfig(loss=0.2, loss_burst=6.0, seed=10), 5, 3000)
    assert other != a  # the seed picks the pattern
    # the two directions are two channels: traffic one way does not move the other's
    step = [0]
    f = Faults(cfg)
    f.use_steps(lambda: step[0])
    mixed = []
    for k in range(3000):
        step[0] = k
        fates = []
        for j in range(5):
            f.drop(b"sent %d" % j, inbound=False)
            f.drop(b"sent again %d" % j, inbound=False)
            fates.append(f.drop(b"datagram %d of step %d" % (j, k), inbound=True))
        mixed.append(fates)
    assert mixed == a


@pytest.mark.parametrize("loss, burst", [(0.2, 0.5), (0.2, 0.0), (0.2, float("nan")),
                                         (0.2, float("inf")), (0.2, 2e6), (0.9, 2.0)])
def test_loss_burst_out_of_range_is_refused(loss, burst):
    with pytest.raises(SimConfigError) as info:
        FaultConfig(loss=loss, loss_burst=burst)
    assert info.value.field == "--loss-burst"


def test_loss_burst_limits_accepted():
    FaultConfig(loss=0.9, loss_burst=9.0)  # the mean good run is then one datagram
    FaultConfig(loss=0.0, loss_burst=1e6)


def test_the_cli_refuses_a_bad_loss_burst_in_one_line():
    p = subprocess.run([sys.executable, "-m", "sim", "--loss", "0.2", "--loss-burst", "0.5",
                        "--duration", "30"], capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and lines[0].startswith("flock-sim: error: ")
    assert "--loss-burst" in lines[0] and "Traceback" not in p.stderr
