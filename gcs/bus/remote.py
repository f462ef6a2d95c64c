"""Remote plans: :class:`RemoteWeights`, the controller's planner when the nodes plan
(``gcs --planner remote``, :func:`gcs.bus.attach_bus` with ``remote=True``)."""

from __future__ import annotations

import numpy as np

from .fleetbus import FleetBus
from .keys import DEFAULT_REMOTE_AGE

__all__ = ["RemoteWeights", "LOCKSTEP_WAIT"]

LOCKSTEP_WAIT = 2.0
"""Wall s :class:`RemoteWeights` waits for the live nodes' plans in lockstep."""


class RemoteWeights:
    """A weight planner for the bridge's controller that plans on the bus (``--planner
    remote`` with no edit of :mod:`gcs.control.loop`): :meth:`weights` puts the tick's snapshot
    on ``flock/F/state`` (with ``tick``), waits up to ``wait`` wall s for the nodes' plans
    of that tick, and returns their weight rows; ``plan_tick`` then computes the same v*
    as the nodes. Rows of UAVs without a fresh plan (older than ``max_age`` clock s, or
    made from another set of vehicles) come from ``fallback`` (the local planner), and
    the bus reports them (``remote_stale`` events). Installed by :func:`attach_bus`.

    ``last_sources``: per row of the last tick, "remote" (this tick's plan), "late" (an
    earlier tick's, still fresh) or "fallback"."""

    name = "remote"

    def __init__(self, bus: FleetBus, bridge, fallback, max_age: float = DEFAULT_REMOTE_AGE,
                 wait: float = 0.02) -> None:
        self.bus, self.bridge, self.fallback = bus, bridge, fallback
        self.max_age, self.wait = float(max_age), float(wait)
        self.last_sources: list[str] = []
        self.last_tick: int | None = None
        self.exact_ticks: list[int] = []
        """Ticks whose every row came from a node's plan of that tick."""

    def _fresh_vehicles(self, snap) -> list | None:
        """The controller's fresh vehicles of this tick, in its row order (None if they
        cannot be matched exactly to the snapshot)."""
        ctl = self.bridge.controller
        fresh = ctl.tick_vehicles
        if ctl.log is None or not fresh or len(fresh) != len(snap.velocities):
            return None
        return list(fresh)

    def weights(self, snap, cfg, rng) -> np.ndarray:
        """(K, K) weights of the snapshot (see the class docstring)."""
        fresh = self._fresh_vehicles(snap)
        if fresh is None:
            self.last_sources = ["fallback"] * len(snap.velocities)
            return self.fallback.weights(snap, cfg, rng)
        bridge, fleet = self.bridge, self.bridge.fleet
        log = bridge.controller.log
        # the controller marks its tick's rows included just before planning: that is k
        k = int(np.flatnonzero(log.included.any(axis=1)).max())
        ids = [v.sysid for v in fresh]
        self.bus.publish_state(float(log.t[k]), ids, snap.positions, snap.velocities,
                               snap.yaw, [v.mode for v in fresh], [v.armed for v in fresh],
                               bridge.clock.now() - fleet.t_seen[[v.slot for v in fresh]],
                               tick=k, scenario=bridge.scenario.name,
                               want_weights=True,
                               guidance=bridge.controller.guidance)
        # in lockstep the simulator waits too: a busy machine's slow node costs wall time,
        # not a fallback row
        wait = max(self.wait, LOCKSTEP_WAIT) if bridge.clock.lockstep \
            else self.wait
        # blocks the loop at most ``wait`` s (the round trip is ~5-10 ms): plan_tick asks
        # for the weights synchronously, from inside the controller's tick; only the UAVs
        # whose planners are alive (a fresh plan of any tick) are waited for
        rows = self.bus.wait_weights(ids, k, wait, max_age=self.max_age)
        self.bus.remote_setpoints(max_age=self.max_age, sysids=ids)  # reports hand-overs
        w = None
        sources = []
        out = np.zeros((len(ids), len(ids)))
        for i, s in enumerate(ids):
            if s in rows:
                out[i] = rows[s][0]
                sources.append("remote" if rows[s][1] == k else "late")
            else:
                if w is None:
                    w = self.fallback.weights(snap, cfg, rng)
                out[i] = w[i]
                sources.append("fallback")
        self.last_sources, self.last_tick = sources, k
        if all(src == "remote" for src in sources):
            self.exact_ticks.append(k)
        return out
