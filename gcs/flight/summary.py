"""The summary of a flight (``gcs``'s last lines, ``gcs --json``,
:class:`gcs.flight.assemble.FlightReport`).

:func:`summary` turns what :meth:`gcs.flight.mission.Bridge.fly` learned into the figures a
user reads: who flew, the links, the tick latency, the flock's metrics (CTOHA, CTOYA,
closest pair, obstacle clearance, per phase), the prediction residual, the simulator's
own figures and whether this machine held the flight (:mod:`gcs.flight.capacity`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from planner import jsonline

from .mission import Bridge, FlightResult

__all__ = ["summary", "print_summary", "summary_json", "SIM_FIGURES"]


def _residual_figures(residuals: list[float]) -> dict:
    """Median, 99th percentile and largest prediction residual, m (None without any)."""
    r = np.asarray(residuals, dtype=float)
    r = r[np.isfinite(r)]
    if not r.size:
        return dict.fromkeys(("prediction_residual_m_median", "prediction_residual_m_p99",
                              "prediction_residual_m_max"))
    return {"prediction_residual_m_median": float(np.median(r)),
            "prediction_residual_m_p99": float(np.percentile(r, 99)),
            "prediction_residual_m_max": float(r.max())}


def _stream_figures(vehicles: list) -> dict:
    """Median messages/s per vehicle once unused streams were off, and the ids turned off
    (gcs/mavlink/streams.py)."""
    rates = [v.quiet_rate for v in vehicles if math.isfinite(v.quiet_rate)]
    return {"telemetry_msgs_per_s_median": float(np.median(rates)) if rates else None,
            "streams_turned_off": sorted({m for v in vehicles for m in v.silenced})}


def summary(result: FlightResult, bridge: Bridge, sim_stats: dict | None = None) -> dict:
    """The figures printed after a flight: the fleet's, the flock phase's and its
    metrics, the planner's, the clock's and lockstep's, signing's, the simulator's
    (``sim_stats``, flock-sim's ``--stats``) and the capacity verdict."""
    from ..mavlink.timesync import median_rtt
    reports = result.reports
    rtt = median_rtt(bridge.fleet.by_slot)
    out: dict[str, Any] = {
        "scenario": bridge.scenario.name, "vehicles": len(reports),
        "flew": sorted(s for s, r in reports.items() if r.flew),
        "refused": {str(s): r.failure for s, r in sorted(reports.items()) if r.failure},
        "link_losses": sum(r.lost for r in reports.values()),
        "lost_sysids": sorted(s for s, r in reports.items() if r.lost),
        "landed": sorted(s for s, r in reports.items() if r.landed),
        "arm_attempts": {str(s): r.arm_attempts for s, r in sorted(reports.items())},
        "not_ready": bridge.refusals.summary(),  # every refusal heard, repeats counted
        "prepare_s": _prepare_s(result.events),
        "collision_reports": sum(1 for e in result.events if e.kind == "statustext"
                                 and "Collision" in e.text),
        "interrupted": result.interrupted, "speedup": bridge.clock.speedup,
        "link_quality_min": min((v.link_quality for v in bridge.fleet.by_slot), default=None),
        **bridge.fleet.order_stats(),  # samples_out_of_order, _duplicate
        "timesync_rtt_ms_median": None if rtt is None else rtt * 1e3,
        "links": result.link_stats,
        **_stream_figures(bridge.fleet.by_slot),
        "speed_limits_ms": {str(s): v for s, v in bridge.limits.speed_limits().items()},
        "speed_limits_restored": all(c.settled for c in bridge.limits.changes.values()),
    }
    fl = result.log
    if fl is not None and len(fl.t) > 1:
        lat = fl.latency[np.isfinite(fl.latency)]
        out.update({
            "ticks": int(len(fl.t) - 1), "mission_s": float(fl.t[-1]),
            "first_tick_s": float(fl.t[fl.executed()][0]) if fl.executed().any() else None,
            "setpoints_sent": int(fl.setpoints_sent), "setpoints_guarded": int(fl.guarded),
            # a vehicle's setpoints per vehicle second (each tick's burst and the resends)
            "setpoint_hz": float(fl.setpoints_sent / len(fl.sysids) / fl.t[-1])
            if len(fl.sysids) and fl.t[-1] > 0 else None,
            "setpoint_rate_hz": float(bridge.controller.cfg.setpoint_rate),
            "planner_guard": {"fixed": bridge.controller.guard_stats.fixed,
                              "hold": bridge.controller.guard_stats.hold,
                              "raised": bridge.controller.guard_stats.raised,
                              "cleared": bridge.controller.guard_stats.cleared,
                              "braked": bridge.controller.guard_stats.braked},
            "missed_ticks": int(fl.missed_ticks), "overrun": fl.overrun,
            "prediction_ms_median": float(np.median(bridge.controller.prediction_s) * 1e3)
            if bridge.controller.prediction_s else None,
            **_residual_figures(bridge.controller.residuals),
            "stale_reports": len(fl.stale_reports),
            "stale_sysids": sorted({s for _, s, _ in fl.stale_reports}),
            "latency_ms_median": float(np.median(lat) * 1e3) if lat.size else None,
            "latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
            "wall_s": float(fl.wall_time),
            "bridge_cpu_percent": 100.0 * fl.cpu_time / fl.wall_time if fl.wall_time else None,
            "survivors": [fl.sysids[j] for j in fl.survivors()],
            "ctoha_s": None, "ctoya_s": None, "min_distance_m": None, "min_clearance_m": None,
            "collisions": None,
        })
        if len(fl.survivors()):
            from planner.metrics import pair_distance_series, phase_settling, summarise
            run = fl.as_run()
            m = summarise(run, bridge.flock)
            pd = pair_distance_series(run.positions)
            phases = phase_settling(run.t, run.speed, run.yaw, run.delta,
                                    bridge.scenario.segments(), bridge.flock)
            out.update({
                "ctoha_s": m.ctoha, "ctoya_s": m.ctoya, "min_distance_m": m.min_distance,
                "min_clearance_m": m.min_clearance,
                "collisions": int(np.triu(pd < bridge.flock.d_ii, 1).any(axis=0).sum()),
                "phases": [p.as_dict() for p in phases],
            })
    clips = _network_clips(bridge.controller.planner)
    if clips is not None:
        out["network_clips"] = clips
    out.update(_runtime_figures(bridge, sim_stats))
    from .capacity import verdict  # did this machine hold the flight
    out["capacity"] = verdict(out)
    return out


SIM_FIGURES = ("achieved_speedup", "cpu_percent", "sim_time_s", "collisions", "setpoints",
               "setpoints_ignored", "setpoints_nonfinite", "lag_events", "min_distance_m",
               "min_distance_at_s", "vehicles", "simulators", "min_distance_scope",
               "cpu_percent_max", "dropped_by_faults", "reordered_by_faults")
"""The simulator's ``--stats`` kept in the summary (with its signing_ and lockstep_ ones;
``simulators``, ``min_distance_scope`` and ``cpu_percent_max`` with several:
:func:`gcs.flight.sitl.merge_stats`)."""


def _runtime_figures(bridge: Bridge, sim: dict | None) -> dict:
    """How the plans came (--planner remote), the clock's slip, lockstep's and signing's
    counters, and the simulator's own figures."""
    out: dict[str, Any] = {}
    planner = bridge.controller.planner
    if planner.name == "remote":
        out["remote_ticks_exact"] = len(planner.exact_ticks)
    out["clock_slip_s"] = bridge.clock.slip
    if bridge.lockstep is not None:
        out["lockstep"] = bridge.lockstep.stats()
    if bridge.links.signature_check is not None:
        out["signing"] = dict(bridge.links.signature_check.counters)
    if sim:
        out["sim"] = {k: sim.get(k) for k in SIM_FIGURES}
        out["sim"].update({k: v for k, v in sim.items()
                           if k.startswith(("signing_", "lockstep_"))})
    return out


def _network_clips(planner: Any) -> dict | None:
    """The network's clip counts (outputs clipped to the weight bounds), None for another
    planner."""
    from planner.nn import NNWeights

    return planner.clips.as_dict() if isinstance(planner, NNWeights) else None


def print_summary(s: dict) -> None:
    """The summary as the lines ``gcs`` prints after a flight."""
    from planner.metrics import PART_NAMES, settling_text

    def f(x: Any, unit: str = "") -> str:
        if x is None:
            return "-"
        if isinstance(x, float):
            return "inf" if math.isinf(x) else f"{x:.2f}{unit}"
        return str(x)
    lines = [f"flight: {s['scenario']}, {len(s['flew'])} of {s['vehicles']} vehicles flew"
             + (" (interrupted)" if s["interrupted"] else "")]
    if "ticks" in s:
        lines += [
            f"  CTOHA                {f(s['ctoha_s'], ' s')}",
            f"  CTOYA                {f(s['ctoya_s'], ' s')}",
            *(f"  {PART_NAMES.get(p['mode'], p['mode']):<21}{p['start']:.0f}-{p['end']:.0f} s:"
              f" speed settles {settling_text(p['speed_s'], p['start'])}, yaw "
              f"{settling_text(p['yaw_s'], p['start'])}" for p in s.get("phases", [])),
            f"  min inter-UAV dist   {f(s['min_distance_m'], ' m')}",
            f"  min obstacle clear.  {f(s['min_clearance_m'], ' m')}",
            f"  collisions           {f(s['collisions'])} pairs below D_II "
            f"({s['collision_reports']} reported by vehicles)",
            f"  metrics over         {len(s['survivors'])} vehicles present at every tick"
            + (f"; left out at times: {', '.join(map(str, s['stale_sysids']))}"
               if s['stale_sysids'] else ""),
            f"  setpoints sent       {s['setpoints_sent']} ({s['setpoints_guarded']} guarded)",
            f"  ticks                {s['ticks']} ({s['missed_ticks']} missed), tick latency "
            f"median {f(s['latency_ms_median'], ' ms')}, p99 {f(s['latency_ms_p99'], ' ms')}",
            f"  bridge CPU           {f(s['bridge_cpu_percent'], ' %')} of one core "
            f"over {f(s['wall_s'], ' s')} wall",
        ]
    lines.append(f"  link losses          {s['link_losses']}"
                 + (f" (sysids {', '.join(map(str, s['lost_sysids']))})" if s['lost_sysids']
                    else ""))
    for name, st in s.get("links", {}).items():  # frames a link could not send, if any
        if isinstance(st, dict) and st.get("unsent"):
            why = ", ".join(f"{r} {n}" for r, n in st.get("unsent_reasons", {}).items())
            lines.append(f"  not sent             {st['unsent']} frames on {name}"
                         + (f" ({why})" if why else ""))
    for sysid, why in s["refused"].items():
        lines.append(f"  vehicle {sysid} did not fly: {why}")
    for r in s.get("not_ready", []):
        lines.append(f"  not ready            {_vehicles(r['vehicles'])}: {r['reason']} "
                     f"(heard {r['times']} times)")
    lines.append(f"  landed               {len(s['landed'])} of {len(s['flew'])}")
    if s.get("sim"):
        lines.append(f"  simulator            achieved speedup {s['sim']['achieved_speedup']}, "
                     f"{s['sim']['collisions']} collisions, "
                     f"{s['sim']['setpoints_nonfinite']} non-finite setpoints")
    if s.get("capacity"):
        from .capacity import verdict_line
        lines.append(verdict_line(s["capacity"], len(s["flew"])))
    if s.get("recording"):
        lines.append(f"  recording            {s['recording']}")
    print("\n".join(lines), flush=True)


def _prepare_s(events: list) -> float | None:
    """Vehicle s from the first vehicle heard to the flock phase's start (discovery,
    streams, arming, takeoff), or None when the flight did not get that far (or started
    airborne: no preparation)."""
    heard = [e.t for e in events if e.kind == "discovered"]
    flock = [e.t for e in events if e.kind == "flock"]
    armed = any(e.kind == "armed-all" or e.kind == "airborne" for e in events)
    return float(flock[0] - heard[0]) if heard and flock and armed else None


def _vehicles(ids: list[int]) -> str:
    from ..mavlink.fleet import sysid_ranges
    return f"vehicle {ids[0]}" if len(ids) == 1 else f"vehicles {sysid_ranges(ids)}"


def summary_json(s: dict) -> str:
    """The summary as one line of strict JSON (``gcs --json``): no Infinity or NaN, which
    JSON does not have (:func:`planner.jsonline.json_safe` makes them null; anything left
    over raises)."""
    return jsonline.dumps(s)
