"""Unit tests of the bridge: URLs, the setpoint guard, modes, flat earth, FlightLog."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs.control.guard import guard_setpoints
from gcs.errors import GcsConfigError, LinkUrlError
from gcs.mavlink.commands import mode_name, mode_params
from gcs.mavlink.fleet import FlatEarth
from gcs.mavlink.link import parse_url
from gcs.mavlink.wire import VELOCITY_MASK
from gcs.mavlink.wire import velocity_message as velocity_setpoint


@pytest.mark.parametrize("url, kind, host, port", [
    ("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
    ("udp:127.0.0.1:14550", "udpin", "127.0.0.1", 14550),
    ("udpout:10.0.0.2:14557", "udpout", "10.0.0.2", 14557),
    ("tcp:127.0.0.1:5760", "tcp", "127.0.0.1", 5760),
])
def test_parse_url(url: str, kind: str, host: str, port: int) -> None:
    ep = parse_url(url)
    assert (ep.kind, ep.host, ep.port) == (kind, host, port)


def test_parse_serial() -> None:
    assert parse_url("serial:/dev/ttyUSB0:921600").device == "/dev/ttyUSB0"
    assert parse_url("/dev/ttyACM0,115200").baud == 115200


@pytest.mark.parametrize("bad", ["", "udpin:14550", "tcp:host:99999", "tcp:host:0",
                                 "http://x", "serial:/dev/x:12345", "udpout::5"])
def test_parse_url_rejects(bad: str) -> None:
    with pytest.raises(LinkUrlError) as err:
        parse_url(bad)
    assert repr(bad) in str(err.value) and "\n" not in str(err.value)


weird = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                  st.floats(-1e300, 1e300), st.sampled_from([0.0, -0.0, 1e-320, 1e308]))


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(0, 12), st.just(2)), elements=weird),
       arrays(np.float64, st.tuples(st.just(12), st.just(2)), elements=weird),
       st.floats(0.5, 50.0))
def test_guard_always_safe(v: np.ndarray, fallback: np.ndarray, v_max: float) -> None:
    fb = fallback[: len(v)]
    safe, changed = guard_setpoints(v, fb, v_max)
    assert safe.shape == v.shape
    assert np.isfinite(safe).all()
    assert (np.hypot(safe[:, 0], safe[:, 1]) <= v_max).all()
    ok = np.isfinite(v).all(axis=1) & (np.hypot(v[:, 0], v[:, 1]) <= v_max)
    assert np.array_equal(safe[ok], v[ok]) and not changed[ok].any()
    # a long finite row keeps its direction
    long = np.isfinite(v).all(axis=1) & ~ok & (np.abs(v).max(axis=1) > 1e-3)
    for a, b in zip(v[long], safe[long], strict=True):
        a = a / np.abs(a).max()
        assert a @ b > 0


def test_guard_examples() -> None:
    v = np.array([[np.nan, 1.0], [np.inf, 0.0], [1e308, 1e308], [3.0, 4.0], [-30.0, 40.0]])
    fb = np.array([[1.0, 2.0], [np.nan, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    safe, changed = guard_setpoints(v, fb, 15.0)
    assert np.allclose(safe[0], [1.0, 2.0]) and np.allclose(safe[1], [0.0, 0.0])
    assert np.allclose(safe[2], [15 / math.sqrt(2)] * 2)
    assert np.allclose(safe[3], [3.0, 4.0]) and np.allclose(safe[4], [-9.0, 12.0])
    assert changed.tolist() == [True, True, True, False, True]


def test_velocity_setpoint_message() -> None:
    m = velocity_setpoint(7, 1, 3.0, -4.0)
    assert (m.target_system, m.type_mask, m.coordinate_frame) == (7, VELOCITY_MASK, 1)
    assert (m.vx, m.vy, m.vz) == (3.0, -4.0, 0.0) and VELOCITY_MASK == 3527


def test_modes() -> None:
    assert mode_params("ardupilot", "guided") == ("GUIDED", (1.0, 4.0, 0.0))
    assert mode_params("ardupilot", "land") == ("LAND", (1.0, 9.0, 0.0))
    assert mode_params("px4", "guided") == ("OFFBOARD", (1.0, 6.0, 0.0))
    assert mode_params("px4", "land") == ("AUTO.LAND", (1.0, 4.0, 6.0))
    assert mode_name("px4", (4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert mode_name("ardupilot", 4) == "GUIDED"


def test_flat_earth_by_hand() -> None:
    """One degree is 6 378 137 m x pi / 180 = 111 319.49 m north; east, that times
    cos(lat0): 55 659.75 m at 60 deg. The bridge and the simulator share this one
    conversion (planner.geo), so a position sent comes back where it was."""
    assert np.allclose(FlatEarth(0.0, 0.0).to_ne(1.0, 0.0), [111_319.4908, 0.0], atol=1e-3)
    assert np.allclose(FlatEarth(60.0, 7.0).to_ne(60.0, 8.0), [0.0, 55_659.7454], atol=1e-3)
    geo = FlatEarth(-35.36, 149.16)
    lat, lon = geo.to_latlon(np.array([123.4, -567.8]))
    assert np.allclose(geo.to_ne(float(lat), float(lon)), [123.4, -567.8], atol=1e-6)


def test_flight_log_survivors_ignore_missed_ticks() -> None:
    from gcs.record.flightlog import FlightLog
    log = FlightLog.empty([1, 2, 3], 4, np.zeros((0, 3)), 0.5)
    log.included[:] = True
    log.included[2] = False          # a missed tick: nobody sampled
    log.included[3, 1] = False       # vehicle 2 left out once
    assert log.survivors().tolist() == [0, 2]
    run = log.as_run()
    assert run.t.tolist() == [0.0, 0.5, 1.5, 2.0] and run.positions.shape == (4, 2, 2)
    assert run.v_target.shape == (3, 2, 2) and run.weights.shape == (3, 2, 2)
    assert run.meta["sysids"] == [1, 3]


def test_fleet_table_fits_49_vehicles() -> None:
    from types import SimpleNamespace

    from pymavlink.dialects.v20 import ardupilotmega as M
    from rich.console import Console

    from gcs.mavlink.clock import Clock
    from gcs.mavlink.fleet import Fleet
    from gcs.record.table import FleetTable

    clock = Clock()
    fleet = Fleet(clock, origin=(-35.0, 149.0), mode_name=mode_name)
    link = SimpleNamespace(name="udpin:127.0.0.1:0")
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     M.MAV_MODE_FLAG_SAFETY_ARMED, 4, M.MAV_STATE_ACTIVE, 3)
    parser = M.MAVLink(None)
    for sysid in range(1, 50):
        enc = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
        msg = parser.parse_buffer(hb.pack(enc))[0]
        fleet.handle(link, ("127.0.0.1", 1), msg)
    bridge = SimpleNamespace(fleet=fleet, clock=clock, controller=SimpleNamespace(sent=0))
    import io
    console = Console(width=160, record=True, file=io.StringIO())
    console.print(FleetTable(console).render(bridge, 12.5))
    text = console.export_text()
    lines = text.splitlines()
    assert len(lines) <= 28, len(lines)  # two side-by-side tables, one screen
    assert "GUIDED" in text and "mission t =   12.5 s" in text
    assert all(f" {s} " in text for s in (1, 25, 26, 49))


def test_setpoint_stream_widens_to_every_participant() -> None:
    """PX4 vehicles get a zero-velocity stream before OFFBOARD; when the flight starts, the
    resends must cover every participant (a mixed fleet's ArduPilot vehicles too), not
    only the vehicles of the first stream."""
    import asyncio
    from types import SimpleNamespace

    from gcs.control.loop import ControlConfig, FlockController
    from gcs.mavlink.clock import Clock
    from planner.config import FlockConfig
    from planner.scenario import load_scenario

    sent: dict[int, int] = {1: 0, 2: 0}

    def vehicle(slot: int):
        def send(msg) -> None:
            sent[msg.target_system] += 1
        return SimpleNamespace(slot=slot, sysid=slot + 1, target=slot + 1, compid=1, send=send,
                               setpoint_t=0.0, link=None)

    px4, ardupilot = vehicle(0), vehicle(1)
    ctl = FlockController(None, Clock(), load_scenario("paper-5"), None, FlockConfig(),
                          ControlConfig(setpoint_rate=50.0), np.random.default_rng(0))

    async def until(pred, timeout: float = 60.0) -> bool:
        """Wait for ``pred()`` (a generous deadline, not the expected wait)."""
        deadline = asyncio.get_running_loop().time() + timeout
        while not pred() and asyncio.get_running_loop().time() < deadline:
            await asyncio.sleep(0.005)
        return bool(pred())

    async def main() -> None:
        ctl.targets[px4.slot] = np.zeros(2)  # zero velocity before OFFBOARD
        ctl.start_stream([px4])
        assert await until(lambda: sent[1] >= 2), sent
        assert sent[2] == 0  # two resends to the PX4 vehicle, none to the other
        ctl.targets[ardupilot.slot] = np.array([10.0, 0.0])  # the first tick's setpoint
        ctl.start_stream([px4, ardupilot])  # the flock phase over both
        before = dict(sent)
        assert await until(lambda: sent[2] - before[2] >= 4 and sent[1] - before[1] >= 4), \
            sent
        ctl.stop_stream()
        ctl.start_stream([px4])  # a stream over all already: nothing restarted
        assert ctl.streaming
        ctl.stop_stream()

    asyncio.run(main())


def test_a_tick_s_new_setpoint_is_sent_in_a_burst_of_copies() -> None:
    """Three copies 0.02 s apart (ControlConfig.burst): at 30 % loss a lone copy would
    leave 30 % of the vehicles on their previous setpoint for a resend period. A vehicle
    whose setpoint changed before the burst ended gets no stale copy."""
    import asyncio
    from types import SimpleNamespace

    from gcs.control.loop import ControlConfig, FlockController
    from gcs.mavlink.clock import Clock
    from planner.config import FlockConfig
    from planner.scenario import load_scenario

    sent: list[tuple[float, int, float]] = []
    clock = Clock(lockstep=True)  # time moves only when the test says: any machine, any load

    def vehicle(slot: int):
        def send(msg) -> None:
            sent.append((clock.now(), msg.target_system, msg.vx))
        return SimpleNamespace(slot=slot, sysid=slot + 1, target=slot + 1, compid=1, send=send,
                               setpoint_t=0.0, link=None)

    a, b = vehicle(0), vehicle(1)
    ctl = FlockController(None, clock, load_scenario("paper-5"), None, FlockConfig(),
                          ControlConfig(), np.random.default_rng(0))

    async def main() -> None:
        clock.advance(0.0)
        for v, vx in ((a, 5.0), (b, 6.0)):
            ctl.targets[v.slot] = np.array([vx, 0.0])
            ctl._send(v, ctl.targets[v.slot])
        ctl._start_burst([a, b])
        await asyncio.sleep(0)  # the burst starts at t = 0
        for i in range(1, 14):  # 10 ms a step
            clock.advance(i * 0.01)
            for _ in range(5):
                await asyncio.sleep(0)
            if i == 3:  # after the second copy (0.02 s), before the third (0.04 s)
                ctl.targets[b.slot] = np.array([7.0, 0.0])  # b's next setpoint

    asyncio.run(main())
    to_a = [(t, vx) for t, s, vx in sent if s == 1]
    to_b = [(t, vx) for t, s, vx in sent if s == 2]
    assert [vx for _, vx in to_a] == [5.0, 5.0, 5.0]
    assert np.diff([t for t, _ in to_a]) == pytest.approx([0.02, 0.02], abs=1e-9)
    assert [vx for _, vx in to_b] == [6.0, 6.0]     # the third would have been stale
    with pytest.raises(GcsConfigError):
        ControlConfig(burst=0)


class _DeafVehicle:
    """Stands in for a vehicle on a lossy link: the first ``lost`` COMMAND_LONGs never
    arrive; the next is ACKed at once. Records each send's time on ``clock``'s
    ``wall_now`` (the clock the command's timeouts are measured on)."""

    autopilot, compid = "ardupilot", 1

    def __init__(self, lost: int, clock) -> None:
        import asyncio
        self.sysid = self.target = 7  # fleet-wide id and MAVLink sysid: one link
        self.lost, self.sent, self.acks, self.clock = lost, [], {}, clock
        self.commanding = asyncio.Lock()

    def send(self, msg) -> None:
        import asyncio

        from pymavlink.dialects.v20 import ardupilotmega as M
        loop = asyncio.get_running_loop()
        self.sent.append((self.clock.wall_now(), msg.command, msg.confirmation))
        if len(self.sent) > self.lost:
            ack = M.MAVLink_command_ack_message(msg.command, M.MAV_RESULT_ACCEPTED)
            loop.call_soon(self.acks[msg.command], ack)

    def last_text(self, since=None):
        return None


@pytest.mark.parametrize("speedup, every", [(1.0, 0.02), (10.0, 0.05)])
def test_a_stopping_command_is_resent_at_the_setpoint_period(speedup, every):
    """Land (and hold, RTL) is resent every 0.02 vehicle s (at least 5 wall ms: in lockstep,
    where command timeouts count vehicle s, 0.02 at speedup 1 and 0.05 at 10) until ACKed,
    not after the 1 s command timeout: a vehicle
    that missed it would fly on at flock speed while the others brake (at 30 % loss the
    49-UAV flock's closest pair was 2.1 m at the landing; with resends every 0.1 s 4.1 m,
    in the flight; at 30 % + 200 ms 0.1 s still let one landing of 67 reach 0.83 m).

    In lockstep, the clock moved by the test to each time something waits for, so the
    resend times are the command's own on any machine, however busy."""
    import asyncio

    from pymavlink.dialects.v20 import ardupilotmega as M

    from gcs.control.loop import ControlConfig
    from gcs.flight.mission import Bridge, MissionConfig
    from planner.scenario import load_scenario
    from planner.weights import FixedWeights

    bridge = Bridge(["udpin:127.0.0.1:0"], load_scenario("paper-5"), FixedWeights(),
                    MissionConfig(), ControlConfig(), speedup=speedup, lockstep=True)
    got_every, retries = bridge.stop_timing()
    assert got_every == pytest.approx(every)
    assert (retries + 1) * every >= 4.0 - 1e-9  # as long in all as 4 tries of 1 s
    clock = bridge.clock
    v = _DeafVehicle(lost=3, clock=clock)

    async def main() -> None:
        clock.advance(0.0)  # the simulator's first report: t = 0
        land = asyncio.ensure_future(bridge._finish_one(v, "land"))
        while not land.done():
            for _ in range(20):  # let everything run that can before time moves
                await asyncio.sleep(0)
            due = clock.next_deadline()
            if not land.done():
                assert due is not None, "the command waits for nothing in time"
                clock.advance(due)
        await land

    asyncio.run(main())
    times = [t for t, _, _ in v.sent]
    assert [(c, k) for _, c, k in v.sent] == [(M.MAV_CMD_NAV_LAND, k) for k in range(4)]
    assert times == pytest.approx([0.0, every, 2 * every, 3 * every], abs=1e-5), times


def _strict_json(text: str):
    """``text`` parsed as strict JSON: Infinity, -Infinity or NaN fail the test."""
    import json
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))


def _summary_with_never_and_nan() -> dict:
    """A summary as a flight that never settled and had no tick latency leaves it: CTOHA
    and a phase's settling "never" (inf), figures of empty sets NaN, numpy values."""
    return {"scenario": "paper-5", "flew": [1, 2], "landed": [1, 2], "interrupted": False,
            "ctoha_s": math.inf, "ctoya_s": 12.5, "latency_ms_median": math.nan,
            "latency_ms_p99": np.float64("nan"), "min_distance_m": np.float32(3.25),
            "clock_slip_s": -math.inf, "ticks": np.int64(16), "flag": np.bool_(True),
            "phases": [{"mode": "track", "start": 0.0, "end": 8.0, "speed_s": math.inf,
                        "yaw_s": np.float64(4.0)}],
            "links": {"udpin:127.0.0.1:0": (np.int32(3), math.nan)},
            "streams_turned_off": {83, 36}, "sim": {"min_distance_m": np.array([2.5, np.inf])}}


def test_summary_json_is_strict_json_with_null_for_never_and_nan():
    from gcs.flight.summary import summary_json

    got = _strict_json(summary_json(_summary_with_never_and_nan()))
    assert got == {"scenario": "paper-5", "flew": [1, 2], "landed": [1, 2],
                   "interrupted": False, "ctoha_s": None, "ctoya_s": 12.5,
                   "latency_ms_median": None, "latency_ms_p99": None, "min_distance_m": 3.25,
                   "clock_slip_s": None, "ticks": 16, "flag": True,
                   "phases": [{"mode": "track", "start": 0.0, "end": 8.0, "speed_s": None,
                               "yaw_s": 4.0}],
                   "links": {"udpin:127.0.0.1:0": [3, None]},
                   "streams_turned_off": [36, 83], "sim": {"min_distance_m": [2.5, None]}}


def test_gcs_json_prints_strict_json(monkeypatch, capsys):
    """``gcs --json`` as it prints the summary of a flight (the flight itself stood in for):
    one line of strict JSON, exit status 0 (it flew)."""
    from types import SimpleNamespace

    import gcs.cli

    report = SimpleNamespace(summary=_summary_with_never_and_nan(), flew=True)
    monkeypatch.setattr(gcs.cli, "fly", lambda options: report)
    with pytest.raises(SystemExit) as exc:
        gcs.cli.main(["--sitl", "2", "--no-record", "--quiet", "--json"])
    assert exc.value.code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1, lines
    got = _strict_json(lines[0])
    assert (got["ctoha_s"], got["latency_ms_median"], got["latency_ms_p99"]) == \
        (None, None, None)
    assert got["phases"][0]["speed_s"] is None and got["ctoya_s"] == 12.5
