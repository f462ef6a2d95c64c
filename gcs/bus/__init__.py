"""The Zenoh bus of a fleet (docs/bus.md): the bridge publishes what it knows and hears
operators and remote planner nodes.

===============================  =========================================================
module                           what it holds
===============================  =========================================================
:mod:`gcs.bus.keys`              key space, :class:`BusConfig`, :func:`parse_endpoint`,
                                 :func:`open_session`, :class:`BusError`
:mod:`gcs.bus.schema`            payloads: compact JSON, schema version 1, validation,
                                 typed commands
:mod:`gcs.bus.fleetbus`          :class:`FleetBus`, the bridge's end of the bus
:mod:`gcs.bus.attach`            :func:`attach_bus` (the bridge on the bus, its commands
                                 served), :func:`fleet_telemetry`, :func:`check_command`,
                                 :func:`compose_setpoints`
:mod:`gcs.bus.remote`            :class:`RemoteWeights`: the controller plans on the bus
:mod:`gcs.bus.send`              :func:`send_command`: an operator's command and its ack
:mod:`gcs.bus.options`           :func:`add_bus_arguments`, :func:`bus_config_from_args`
:mod:`gcs.bus.router`            ``python -m gcs.bus --router``: a Zenoh router in Python
:mod:`gcs.bus.node`              ``flock-planner node``: a distributed planner node
:mod:`gcs.bus.monitor`           ``gcs monitor``: the live fleet table, ``--send``
===============================  =========================================================

This package re-exports the names the rest of ``gcs`` uses; the node and the monitor are
programs (import them from their modules: they load the planner and ``rich``).
"""

from .attach import attach_bus, check_command, compose_setpoints, fleet_telemetry
from .fleetbus import FleetBus
from .keys import (
    DEFAULT_ENDPOINT,
    DEFAULT_REMOTE_AGE,
    BusConfig,
    BusError,
    FleetKeys,
    open_session,
    parse_endpoint,
)
from .options import add_bus_arguments, bus_config_from_args
from .remote import RemoteWeights
from .router import main
from .send import send_command

__all__ = ["BusError", "BusConfig", "FleetKeys", "FleetBus", "open_session",
           "parse_endpoint", "add_bus_arguments", "bus_config_from_args", "send_command",
           "fleet_telemetry", "check_command", "compose_setpoints", "attach_bus", "RemoteWeights",
           "DEFAULT_ENDPOINT", "DEFAULT_REMOTE_AGE", "main"]
