"""The control loop's settings (:class:`ControlConfig`, vehicle seconds throughout): the
setpoint stream, the prediction, the lead and spin before each tick, and the overrun
levels of a late tick. Validated on construction (GcsConfigError)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.braking import BrakingConfig

from ..errors import GcsConfigError

__all__ = ["ControlConfig", "CONTROL_LIMITS"]

CONTROL_LIMITS: dict[str, tuple[float, float]] = {
    "setpoint_rate": (1.0, 100.0), "burst": (1, 10), "stale_after": (0.05, 60.0),
    "spin": (0.0, 0.1), "max_lead": (0.0, 1.0), "shaped_lead": (0.0, 2.0),
    "late_caution": (0.0, 10.0), "late_hold": (0.0, 10.0), "age_caution": (0.0, 10.0),
    "age_hold": (0.0, 10.0), "caution_margin": (0.0, 10.0), "caution_speed": (0.1, 1.0),
}
"""Each numeric setting's range, inclusive (s, Hz, m; ``burst`` copies, an int): the one
place these limits are written (``gcs``'s parser takes them from here)."""

_FLAGS = {"setpoint_rate": "--setpoint-rate", "burst": "--setpoint-burst",
          "stale_after": "--stale-after", "shaped_lead": "--shaped-lead"}


@dataclass(frozen=True)
class ControlConfig:
    """Settings of the control loop (vehicle seconds throughout)."""

    setpoint_rate: float = 10.0
    """Setpoints per vehicle second to each vehicle (resends between ticks), Hz."""
    burst: int = 3
    """Copies of each tick's new setpoint, ``burst_gap`` apart, before the resends take
    over (1: just the one): on a lossy link a lost copy would leave the vehicle on the
    previous setpoint for a resend period, which the prediction does not know; three
    copies at 30 % loss make that 2.7 % of ticks instead of 30 %."""
    burst_gap: float = 0.02
    """Vehicle s between the copies of a burst."""
    stale_after: float = 1.0
    """A position older than this (s) leaves its vehicle out of the plan."""
    extrapolate: bool = True
    """Carry each position along its velocity to the tick's instant."""
    predict: bool = True
    """Plan from each vehicle's state predicted to the instant the tick's setpoint acts
    (:mod:`gcs.control.predict`: the sample flown forward through the setpoints already sent,
    over the delay TIMESYNC measures) instead of the snapshot."""
    shaped_lead: float = 0.6
    """s: a vehicle predicted with a shaped response (an autopilot's acceleration-limited
    velocity control, :mod:`gcs.control.response`) is planned from its predicted position carried
    this much further along its velocity: the planner's law assumes eq 1's unit-gain
    response, and a slower one closes its loops late (paper-49 closed loop on the
    arducopter airframe at 5 m/s^2, 20 m/s^3: closest pair 2.35 m without, 3.60 m with
    0.6 s; from rest 1.03 / 3.15 m: python -m sim.closedloop, docs/reliability.md)."""
    braking: BrakingConfig | None = BrakingConfig()
    """The braking guard on every tick with a vehicle of a shaped response
    (:func:`planner.braking.brake_guard`, on the positions the plan used): each pair's
    commanded closing speed held to what it can brake from before ``d_safe``. None: off
    (``--no-braking``). Its ``v_max`` is replaced by the flock's."""
    lead: bool = True
    """Start each tick early by the measured latency."""
    max_lead: float = 0.05
    """Largest lead, s."""
    spin: float = 0.02
    """Wall s the loop busy-waits before each tick (at most 4 % of a tick): a core idle
    for half a second is slow to wake, and at real time the planner's p99 measured here
    was 6.9 ms after a plain sleep, 5.6 ms after a 5 ms spin, 3.2 ms after 20 ms."""
    overrun: bool = True
    """Degrade on purpose when the bridge is late (real time, no lockstep;
    docs/reliability.md "Overruns"): the levels below, by :func:`gcs.control.guard.overrun_level`.
    False flies every plan however late (as the bridge did before it judged a tick by its
    lateness)."""
    late_caution: float = 0.05
    """Vehicle s the tick's sends may be past its instant before the tick is flown at
    CAUTION (planned for the instant the late setpoints will act rather than the one
    past, the flock slowed, a wider berth to silent vehicles): the lead (at most
    ``max_lead``, the same 0.05 s) puts the sends at the instant on an idle machine, so
    later than this the bridge was starved."""
    late_hold: float = 0.5
    """Vehicle s past the instant after which the tick's plan is not flown: every vehicle
    is sent zero velocity (brakes) until the next tick. One ts: a plan sent that late was
    made for states a whole tick old."""
    age_caution: float = 0.5
    """Vehicle s: a median sample age at the tick's instant (the downlink taken off,
    :func:`gcs.control.guard.sample_ages`) above this flies the tick at CAUTION. One ts; the
    samples come at 10 Hz, so on time the median is about 0.1 s plus the uplink."""
    age_hold: float = 1.0
    """Vehicle s: a vehicle whose own sample is older than this at the tick's instant (two
    ts) is sent zero velocity (it brakes) instead of its row of the plan; it stays in the
    plan as the others' neighbour."""
    caution_margin: float = 2.0
    """m added at CAUTION (or with a vehicle held) to the radius the setpoints keep clear
    of silent vehicles (5 m, :func:`gcs.control.guard.keep_clear`): a tick up to ts late with
    relative velocities of 4 m/s is 2 m of error. Not to the flock's separation radius
    d_s: the closed loop on the arducopter airframe keeps 2.35 m at d_s = 6 m and 1.75 m
    at 8 m (a stiffer loop on a slower actuator, docs/reliability.md section 9)."""
    caution_speed: float = 0.8
    """Factor on the flock's common velocity at CAUTION (the mean setpoint; each vehicle's
    difference from it, the separation and collision pushes, is kept whole, so no
    relative velocity is made or weakened by it): a late flock reaches obstacles and new
    phases later, at 8 m/s rather than 10."""

    def __post_init__(self) -> None:
        for name, (lo, hi) in CONTROL_LIMITS.items():
            x = getattr(self, name)
            if not (isinstance(x, (int, float)) and math.isfinite(x) and lo <= x <= hi) \
                    or name == "burst" and not isinstance(x, int):
                raise GcsConfigError(_FLAGS.get(name, name), x, f"{lo:g} to {hi:g}")
        if not (math.isfinite(self.burst_gap) and 0.0 < self.burst_gap <= 0.1):
            raise GcsConfigError("burst_gap", self.burst_gap, "0 to 0.1 s")
        if self.late_hold < self.late_caution:
            raise GcsConfigError("late_hold", self.late_hold,
                                 f"at least late_caution = {self.late_caution:g} s")
        if self.age_hold < self.age_caution:
            raise GcsConfigError("age_hold", self.age_hold,
                                 f"at least age_caution = {self.age_caution:g} s")
