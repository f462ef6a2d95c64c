"""Did this machine hold the flight? (An N it cannot hold is reported, never silently
slowed.)

While flying, the bridge already says so as it happens: a tick sent late is flown at a
degraded level with a warning (``late at t = ...``, :mod:`gcs.control.guard`), a missed tick is a
hold, and a simulator whose clock slips behind its speedup is reported by
:meth:`gcs.control.loop.FlockController._watch_slip` (the mission slows with it). After the
flight :func:`verdict` sums it up for the summary: held or not, why not, and the largest
flock measured to hold on this kind of machine (:data:`MEASURED`, from ``gcs bench
--sweep``, docs/scaling.md).
"""

from __future__ import annotations

from typing import Any

__all__ = ["MEASURED", "TICK_P99_BUDGET_S", "verdict", "verdict_line"]

MEASURED = {"machine": "2-core AMD EPYC VM, shared (docs/scaling.md)", "largest_n": 250,
            "speedup": 1.0}
"""The largest ``gcs --sitl N`` measured to hold at real time here in every run
(docs/scaling.md, 18 December 2026: 250 always; 500 in two sweeps of three; 750 and
1000 over several links never)."""

TICK_P99_BUDGET_S = 0.02
"""Wall s: the tick latency p99 a held flight keeps (the 250-vehicle goal; the
lead that puts the setpoints at the tick's instant is at most 0.05 s)."""


def verdict(s: dict[str, Any]) -> dict[str, Any] | None:
    """``{"held": bool, "reasons": [...], "largest_n_measured": ...}`` for a flight's
    summary ``s`` (:func:`gcs.flight.summary.summary` with ``sim``, ``lockstep`` and
    ``clock_slip_s``), or None for a flight without ticks."""
    if "ticks" not in s:
        return None
    why: list[str] = []
    if s.get("missed_ticks"):
        why.append(f"{s['missed_ticks']} ticks missed")
    over = s.get("overrun") or {}
    late = int(over.get("caution_ticks", 0) or 0) + int(over.get("hold_ticks", 0) or 0)
    if late:
        why.append(f"{late} ticks flown degraded (late)")
    hz, want_hz = s.get("setpoint_hz"), s.get("setpoint_rate_hz")
    if hz is not None and want_hz and hz < 0.95 * want_hz:
        why.append(f"setpoints {hz:.1f} Hz a vehicle < {want_hz:g} Hz")
    p99 = s.get("latency_ms_p99")
    lockstep = bool(s.get("lockstep"))
    if p99 is not None and p99 > TICK_P99_BUDGET_S * 1e3 and not lockstep:
        why.append(f"tick latency p99 {p99:.1f} ms > {TICK_P99_BUDGET_S * 1e3:.0f} ms")
    sim = s.get("sim") or {}
    want = s.get("speedup")
    got = sim.get("achieved_speedup")
    if want and got is not None and got < 0.95 * want:
        why.append(f"lockstep ran at {got:.2f}x of {want:g}x (the machine could not keep "
                   "up; the flight slowed, its outcome did not change)" if lockstep
                   else f"simulator at {got:.2f}x of {want:g}x")
    if not lockstep and sim.get("lag_events"):
        why.append(f"simulator slipped {sim['lag_events']} times")
    slip = s.get("clock_slip_s") or 0.0
    if slip > 0.5:
        why.append(f"mission clock {slip:.1f} s behind the wall clock")
    return {"held": not why, "reasons": why, "largest_n_measured": MEASURED["largest_n"]}


def verdict_line(v: dict[str, Any] | None, n: int) -> str | None:
    """One line for the printed summary."""
    if v is None:
        return None
    if v["held"]:
        return f"  machine              held {n} vehicles"
    return (f"  machine              did NOT hold {n} vehicles: {'; '.join(v['reasons'])} "
            f"(largest measured to hold here: {v['largest_n_measured']}, docs/scaling.md)")
