"""Every background task of the bridge is watched: a task that fails is said (one ERROR
line with its name and cause, a ``task-failed`` event kept in ``Bridge.task_failures``)
and the flight put in a safe state (the setpoint resends and the heartbeat restarted,
bounded; then every vehicle held). A failed stream setup is not counted as set, a refused
``--on-exit hold`` is an error event, a corrupt resume state file a warning.

In-process, one asyncio loop; in lockstep the clock is moved by the test to each time
something waits for."""

from __future__ import annotations

import asyncio
import logging
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.control.loop import ControlConfig
from gcs.control.sending import STREAM_RESTARTS
from gcs.flight import resume
from gcs.flight.mission import Bridge, MissionConfig
from gcs.flight.supervise import TASK_RESTARTS
from planner.scenario import load_scenario
from planner.weights import FixedWeights


def _bridge(**mission) -> Bridge:
    """A bridge on one unopened link, in lockstep (time moves only when the test says)."""
    return Bridge(["udpin:127.0.0.1:0"], load_scenario("paper-5"), FixedWeights(),
                  MissionConfig(**mission), ControlConfig(), lockstep=True)


def _vehicle(slot: int, sent: list) -> SimpleNamespace:
    """A stand-in vehicle that takes setpoints (``send(msg)``) and records them."""
    return SimpleNamespace(slot=slot, sysid=slot + 1, target=slot + 1, compid=1, lost=False,
                           setpoint_t=0.0, link=None, send=sent.append)


async def _settle(steps: int = 50) -> None:
    """Let everything run that can before time moves."""
    for _ in range(steps):
        await asyncio.sleep(0)


async def _drive(clock, done) -> None:
    """Move the lockstep clock to each deadline something waits for until ``done()``."""
    while True:
        await _settle(20)
        if done():
            return
        due = clock.next_deadline()
        assert due is not None, "waits for nothing in time"
        clock.advance(due)


def _errors(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records
            if r.name == "gcs" and r.levelno == logging.ERROR]


def test_a_failed_resend_task_is_said_and_restarted(monkeypatch, caplog) -> None:
    """The resend loop raises once: one ERROR line naming the task and the cause, one
    ``task-failed`` event, and the resends go on in a new task."""
    bridge = _bridge()
    ctl, clock = bridge.controller, bridge.clock
    real, calls = ctl._resend, []

    async def flaky(participants):
        calls.append(len(participants))
        if len(calls) == 1:
            raise RuntimeError("resend broke")
        await real(participants)
    monkeypatch.setattr(ctl, "_resend", flaky)
    sent: list = []
    v = _vehicle(0, sent)

    async def main() -> None:
        clock.advance(0.0)
        ctl.targets[v.slot] = np.array([1.0, 0.0])
        ctl.start_stream([v])
        await _settle()
        assert calls == [1, 1] and ctl.streaming
        for i in range(1, 4):  # the restarted task resends at the setpoint rate
            clock.advance(i / ctl.cfg.setpoint_rate)
            await _settle()
        ctl.stop_stream()

    with caplog.at_level(logging.DEBUG, logger="gcs"):
        asyncio.run(main())
    assert len(sent) >= 3, sent
    [ev] = bridge.task_failures
    assert ev.kind == "task-failed" and ev.level == "error" and ev in bridge.fleet.events
    [line] = _errors(caplog)
    assert "setpoint resend" in line and "RuntimeError: resend broke" in line
    assert "restarted (1 of" in line


@pytest.mark.parametrize("flocking", [False, True])
def test_a_resend_task_failing_again_and_again_holds_every_vehicle(monkeypatch, flocking):
    """After ``STREAM_RESTARTS`` restarts the next failure holds every vehicle: flocking,
    the operator's hold (the loop puts them in their hold mode at its next tick); before,
    each to its hold mode at once."""
    bridge = _bridge()
    ctl, clock = bridge.controller, bridge.clock
    calls, held = [], []

    async def broken(participants):
        calls.append(1)
        raise OSError("socket gone")

    async def set_modes(vehicles, role):
        held.append(([v.sysid for v in vehicles], role))
        return []
    monkeypatch.setattr(ctl, "_resend", broken)
    ctl.set_modes = set_modes
    ctl.running = flocking
    vs = [_vehicle(s, []) for s in range(3)]

    async def main() -> None:
        clock.advance(0.0)
        ctl.start_stream(vs)
        await _settle(200)

    asyncio.run(main())
    assert len(calls) == STREAM_RESTARTS + 1 and not ctl.streaming
    assert len(bridge.task_failures) == STREAM_RESTARTS + 1
    assert "every vehicle held" in bridge.task_failures[-1].text
    if flocking:
        assert ctl.paused and held == []
    else:
        assert held == [([1, 2, 3], "hold")]
        assert all(np.array_equal(ctl.targets[v.slot], np.zeros(2)) for v in vs)


def test_a_failed_heartbeat_is_said_and_restarted(monkeypatch, caplog) -> None:
    """The GCS HEARTBEAT task raises once: said with its cause and running again; the
    timesync task failing every time is restarted ``TASK_RESTARTS`` times, then left."""
    bridge = Bridge(["udpin:127.0.0.1:0"], load_scenario("paper-5"), FixedWeights(),
                    MissionConfig(), ControlConfig())
    real, beats = bridge._heartbeat, []

    async def flaky():
        beats.append(1)
        if len(beats) == 1:
            raise ValueError("bad heartbeat")
        await real()

    async def broken():
        raise KeyError("offset")
    monkeypatch.setattr(bridge, "_heartbeat", flaky)
    monkeypatch.setattr(bridge, "_timesync", broken)

    async def main() -> None:
        await bridge.open()
        try:
            await _settle(200)
            assert len(beats) == 2
            hb = [t for t in bridge._tasks if not t.done()]
            assert len(hb) == 2  # the restarted heartbeat and the watch
        finally:
            bridge.close()

    with caplog.at_level(logging.DEBUG, logger="gcs"):
        asyncio.run(main())
    lines = _errors(caplog)
    assert sum("heartbeat" in ln for ln in lines) == 1
    [hb] = [ln for ln in lines if "heartbeat" in ln]
    assert "ValueError: bad heartbeat" in hb and "restarted" in hb
    sync = [ln for ln in lines if "timesync" in ln]
    assert len(sync) == TASK_RESTARTS + 1 and "not restarted again" in sync[-1]
    assert len(bridge.task_failures) == len(lines)


def test_the_streams_count_leaves_out_a_failed_setup(monkeypatch, caplog) -> None:
    """Three vehicles, the stream setup of one raises: the streams event says 2 of 3 and
    the failure is said with its cause."""
    bridge = _bridge(expect=3)

    async def setup(v):
        if v.sysid == 2:
            raise RuntimeError("no interval")
    monkeypatch.setattr(bridge, "_setup_streams", setup)
    link = SimpleNamespace(name="l", id_offset=0, send=lambda msg, addr=None: None)

    async def main() -> None:
        bridge.clock.advance(0.0)
        for sysid in (1, 2, 3):
            beat = M.MAVLink_heartbeat_message(2, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3)
            beat._header = M.MAVLink_header(0, srcSystem=sysid, srcComponent=1)
            bridge._on_message(link, ("h", sysid), beat)
        await _settle()

    with caplog.at_level(logging.DEBUG, logger="gcs"):
        asyncio.run(main())
    [streams] = [e for e in bridge.fleet.events if e.kind == "streams"]
    assert "set on 2 of 3 vehicles" in streams.text and streams.level == "warning"
    [failed] = bridge.task_failures
    assert failed.sysid == 2 and "RuntimeError: no interval" in failed.text
    assert any("no interval" in r.getMessage() and r.levelno == logging.WARNING
               for r in caplog.records)


class _RefusingVehicle:
    """Stands in for a vehicle that refuses every command (COMMAND_ACK DENIED at once,
    with a STATUSTEXT reason)."""

    autopilot, compid, mode, lost, armed = "ardupilot", 1, "GUIDED", False, True

    def __init__(self) -> None:
        self.sysid = self.target = 7
        self.acks, self.sent = {}, []
        self.commanding = asyncio.Lock()

    def send(self, msg) -> None:
        self.sent.append(msg)
        ack = M.MAVLink_command_ack_message(msg.command, M.MAV_RESULT_DENIED)
        asyncio.get_running_loop().call_soon(self.acks[msg.command], ack)

    def last_text(self, since=None):
        return "Flight mode change failed"


def test_a_refused_hold_at_the_end_is_an_error_event() -> None:
    """``--on-exit hold``: a vehicle that refuses its hold mode is an error event naming
    it and the refusal (it was dropped without a word)."""
    bridge = _bridge(on_exit="hold")
    clock = bridge.clock

    async def main() -> None:
        v = _RefusingVehicle()
        clock.advance(0.0)
        done = asyncio.ensure_future(bridge.finish([v]))
        await _drive(clock, done.done)
        await done
        assert v.sent and all(m.command == M.MAV_CMD_DO_SET_MODE for m in v.sent)

    asyncio.run(main())
    [ev] = [e for e in bridge.fleet.events if e.kind == "refused"]
    assert ev.sysid == 7 and ev.level == "error"
    assert "vehicle 7" in ev.text and "hold" in ev.text and "DENIED" in ev.text.upper()
    assert "Flight mode change failed" in ev.text


@pytest.mark.parametrize("text, wrong", [("{not json", "JSONDecodeError"),
                                         ('{"sysids": [1]}', "start_boot"),
                                         ('{"start_boot": NaN, "sysids": [1], "scenario": '
                                          '"s", "written": 0}', "start_boot")])
def test_a_corrupt_resume_state_is_one_warning(tmp_path, caplog, text, wrong) -> None:
    """A corrupt state file: one WARNING naming the file and what is wrong; the flight
    starts afresh (None). A missing one says nothing."""
    path = tmp_path / "flockbridge-state.json"
    with caplog.at_level(logging.DEBUG, logger="gcs"):
        assert resume.load(path) is None
        assert not caplog.records
        path.write_text(text)
        assert resume.load(path) is None
    [rec] = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert rec.levelno == logging.WARNING and str(path) in rec.getMessage()
    assert wrong in rec.getMessage()


def test_a_failed_bus_command_server_tells_the_operator() -> None:
    """The bus command server raises: a ``task-failed`` error event (kept, and put on the
    bus's events for the operator); the flight is not stopped."""
    from gcs.bus import attach_bus

    bridge = _bridge()
    told: list = []

    def publish_state(*args, **kwargs):
        raise ConnectionError("session closed")
    bus = SimpleNamespace(publish_state=publish_state, commands=list, ack=lambda *a: None,
                          publish_setpoints=lambda *a, **k: None,
                          publish_event=lambda kind, text, *a, **k: told.append((kind, text)))

    async def main() -> None:
        bridge.clock.advance(0.0)
        served = attach_bus(bridge, bus)
        await _settle()
        assert served.done() and not bridge.controller.stop

    asyncio.run(main())
    [ev] = bridge.task_failures
    assert "bus command server" in ev.text and "ConnectionError: session closed" in ev.text
    assert told == [("task-failed", ev.text)]
