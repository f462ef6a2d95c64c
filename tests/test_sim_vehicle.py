"""Unit tests of the simulated autopilot (sim.vehicle), without sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from planner.geo import FlatEarth
from sim.modes import ARDUPILOT, PX4, px4_mode
from sim.physics import HOLD, POS, TAKEOFF, VEL, Fleet
from sim.streams import StreamTable
from sim.telemetry import Telemetry
from sim.vehicle import FORCE_MAGIC, Vehicle

HOME_AMSL = 584.0


class FakeChannel:
    """Collects what the vehicle sends back on the channel it was addressed on."""

    def __init__(self, clock):
        self.sent = []
        self.streams = StreamTable(0.0, None, clock)

    def send(self, msg):
        self.sent.append(msg)

    def of(self, name):
        return [m for m in self.sent if m.get_type() == name]


class Rig:
    """One or more vehicles on a fleet with a manual clock."""

    def __init__(self, profile=ARDUPILOT, n=1, ekf_delay=0.0, params=None):
        self.t = 0.0
        self.steps = 0
        homes = np.array([[0.0, 10.0 * i] for i in range(n)])
        self.fleet = Fleet(homes)
        self.geo = FlatEarth(-35.0, 149.0)
        self.tel = Telemetry(self.fleet, self.geo, np.full(n, HOME_AMSL), lambda: self.steps,
                             clock=lambda: self.t)
        self.events = [[] for _ in range(n)]
        self.vehicles = [Vehicle(i, i + 1, self.fleet, profile, self.geo, HOME_AMSL,
                                 lambda: self.t, self.events[i].append, ekf_delay=ekf_delay,
                                 params=params, encode=self.tel.encode) for i in range(n)]
        self.ch = FakeChannel(lambda: self.t)

    @property
    def v(self):
        return self.vehicles[0]

    def run(self, seconds):
        dt = self.fleet.airframe.dt
        for _ in range(int(round(seconds / dt))):
            self.fleet.step()
            self.steps += 1
            self.t += dt
            if self.steps % 5 == 0:
                for v in self.vehicles:
                    v.update()

    def command(self, cmd, *params, vehicle=0):
        p = list(params) + [0.0] * (7 - len(params))
        msg = M.MAVLink_command_long_message(vehicle + 1, 1, cmd, 0, *p)
        _stamp(msg)
        self.ch.sent.clear()
        self.vehicles[vehicle].handle(msg, self.ch)
        acks = self.ch.of("COMMAND_ACK")
        assert len(acks) == 1 and acks[0].command == cmd
        return acks[0].result

    def texts(self, vehicle=0):
        return [m.text.decode() if isinstance(m.text, bytes) else m.text
                for m in self.events[vehicle] if m.get_type() == "STATUSTEXT"]

    def setpoint(self, mask=3527, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0,
                 frame=M.MAV_FRAME_LOCAL_NED, vehicle=0):
        msg = M.MAVLink_set_position_target_local_ned_message(
            0, vehicle + 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, 0, 0)
        _stamp(msg)
        self.vehicles[vehicle].handle(msg, self.ch)

    def fly(self, alt=10.0, vehicle=0):
        """GUIDED, arm, take off to ``alt`` and wait until there."""
        assert self.command(M.MAV_CMD_DO_SET_MODE, 1, 4, vehicle=vehicle) == 0
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, vehicle=vehicle) == 0
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt,
                            vehicle=vehicle) == 0
        self.run(alt / 2.5 + 4)


def _stamp(msg, sysid=255, compid=190):
    """Give a constructed message a source (as the parser would)."""
    msg.pack(M.MAVLink(None, srcSystem=sysid, srcComponent=compid))


# ---------------------------------------------------------------------- arming
def test_arming_refused_until_position_estimate_ready():
    rig = Rig(ekf_delay=3.0)
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert any("PreArm: Need Position Estimate" in t for t in rig.texts())
    assert not rig.v.armed
    rig.run(3.2)
    assert rig.v.ekf_ready
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert rig.v.armed


def test_force_arm_skips_checks():
    rig = Rig(ekf_delay=3.0)
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC) == 0
    assert rig.v.armed


def test_arming_refused_in_a_mode_that_is_not_armable():
    rig = Rig()
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == 0  # LAND
    assert rig.v.mode.name == "LAND"
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert any("Mode not armable" in t for t in rig.texts())


def test_disarm_in_flight_needs_force():
    rig = Rig()
    rig.fly()
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED
    assert rig.v.armed
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC) == 0
    assert not rig.v.armed and not rig.v.flying


def test_auto_disarm_on_the_ground():
    rig = Rig()
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    rig.run(11.0)
    assert not rig.v.armed


# ---------------------------------------------------------------------- modes
def test_mode_changes_and_refusals_ardupilot():
    rig = Rig()
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == 0
    assert rig.v.mode.name == "GUIDED"
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 3) == M.MAV_RESULT_FAILED  # AUTO: no mission
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 99) == M.MAV_RESULT_FAILED  # unknown
    assert rig.v.mode.name == "GUIDED"
    msg = M.MAVLink_set_mode_message(1, 1, 5)
    _stamp(msg)
    rig.v.handle(msg, rig.ch)
    assert rig.v.mode.name == "LOITER"


def test_guided_needs_position_estimate():
    rig = Rig(ekf_delay=5.0)
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_FAILED


def test_px4_offboard_needs_a_setpoint_stream():
    """Armed (PX4 accepts any mode while disarmed: tests/test_sim_resent_commands.py)."""
    rig = Rig(PX4)
    assert rig.v.mode.name == "AUTO.LOITER"
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    for _ in range(3):
        rig.setpoint(vx=1.0, vz=-1.0)
        rig.run(0.1)
    assert rig.v.mode.name == "AUTO.LOITER"  # stored, not flown
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == 0
    assert rig.v.mode.name == "OFFBOARD"
    assert rig.v.mode.number == px4_mode(6)


def test_px4_offboard_one_setpoint_then_switch():
    """PX4's rule: the last setpoint younger than COM_OF_LOSS_T (1 s), however many came
    before: MAVSDK's offboard flow (one set_velocity_ned, then offboard.start())."""
    rig = Rig(PX4)
    rig.setpoint(vx=0.0)
    rig.run(0.5)
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == 0
    assert rig.v.mode.name == "OFFBOARD"
    late = Rig(PX4)
    assert late.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0  # disarmed: always accepted
    late.setpoint(vx=0.0)
    late.run(1.2)  # older than COM_OF_LOSS_T: refused
    assert late.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert late.v.mode.name == "AUTO.LOITER"


# ---------------------------------------------------------------------- takeoff
def test_takeoff_refused_disarmed_and_outside_guided():
    rig = Rig()
    assert rig.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0  # STABILIZE is armable
    assert rig.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    # ArduCopter refuses a takeoff with no STATUSTEXT (takeoff.cpp do_user_takeoff_U_m())
    assert not any("Takeoff" in t for t in rig.texts())


def test_ardupilot_takeoff_param7_is_relative_altitude():
    rig = Rig()
    rig.fly(alt=12.0)
    assert rig.fleet.alt[0] == pytest.approx(12.0, abs=0.2)
    assert rig.fleet.motion[0] == HOLD
    assert rig.v.mode.name == "GUIDED"


def test_px4_takeoff_param7_is_amsl_and_nan_means_mis_takeoff_alt():
    rig = Rig(PX4, n=2)
    for k, alt in ((0, HOME_AMSL + 8.0), (1, math.nan)):
        assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, vehicle=k) == 0
        assert rig.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt,
                           vehicle=k) == 0
        assert rig.vehicles[k].mode.name == "AUTO.TAKEOFF"
        assert rig.vehicles[k].land_complete  # spooling up (COM_SPOOLUP_TIME 1 s)
    rig.run(1.1)
    assert list(rig.fleet.motion) == [TAKEOFF, TAKEOFF]
    rig.run(12.0)
    assert rig.fleet.alt[0] == pytest.approx(8.0, abs=0.2)
    assert rig.fleet.alt[1] == pytest.approx(2.5, abs=0.2)
    assert rig.vehicles[0].mode.name == "AUTO.LOITER"


def test_land_descends_and_disarms():
    rig = Rig()
    rig.fly(alt=5.0)
    assert rig.command(M.MAV_CMD_NAV_LAND) == 0
    rig.run(15.0)
    assert rig.fleet.alt[0] == 0.0
    assert not rig.v.armed and not rig.v.flying


def test_rtl_returns_home_and_lands():
    rig = Rig()
    rig.fly(alt=5.0)
    rig.setpoint(mask=3576, x=40.0, y=0.0, z=-5.0)  # position target
    rig.run(12.0)
    assert rig.v.local_ned()[0] == pytest.approx(40.0, abs=0.5)
    assert rig.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    rig.run(60.0)
    x, y, z = rig.v.local_ned()
    assert math.hypot(x, y) < 1.5 and z == 0.0
    assert not rig.v.armed


# ---------------------------------------------------------------------- setpoints
def test_velocity_setpoint_type_mask_3527_flies_velocity():
    rig = Rig()
    rig.fly()
    rig.setpoint(3527, vx=10.0, vy=0.0)
    assert rig.fleet.motion[0] == VEL
    for _ in range(16):
        rig.run(0.5)
        rig.setpoint(3527, vx=10.0, vy=0.0)
    vel = rig.fleet.velocity[0]
    assert vel == pytest.approx([10.0, 0.0], abs=0.05)
    assert rig.fleet.alt[0] == pytest.approx(10.0, abs=0.1)  # vz = 0 holds altitude


def test_position_only_mask_flies_to_position():
    rig = Rig()
    rig.fly()
    rig.setpoint(0b110111111000, x=20.0, y=-10.0, z=-15.0)
    assert rig.fleet.motion[0] == POS
    rig.run(15.0)
    x, y, z = rig.v.local_ned()
    assert (x, y, z) == pytest.approx((20.0, -10.0, -15.0), abs=0.3)


def test_invalid_setpoints_are_ignored_and_counted():
    rig = Rig()
    rig.fly()
    rig.setpoint(3527 | 1 ^ 1 | 0, vx=math.nan, vy=1.0)  # NaN in a used field
    assert rig.v.counters["setpoints_nonfinite"] == 1
    rig.setpoint(0b110111111010, x=5.0)  # x used without y
    rig.setpoint(0xFFF)  # everything ignored
    assert rig.v.counters["setpoints_ignored"] == 3
    assert rig.fleet.motion[0] == HOLD
    # NaN in ignored fields is fine (SDKs send it)
    rig.setpoint(3527, x=math.nan, y=math.nan, z=math.nan, vx=6.0, vy=0.0)
    assert rig.fleet.motion[0] == VEL
    assert rig.v.counters["setpoints"] == 1


def test_setpoint_outside_guided_is_refused_with_statustext():
    rig = Rig()
    rig.fly()
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 5) == 0  # LOITER
    rig.setpoint(3527, vx=10.0)
    assert rig.fleet.motion[0] == HOLD
    assert any("Setpoint ignored: mode LOITER" in t for t in rig.texts())


def test_body_frame_velocity_is_rotated_by_heading():
    rig = Rig()
    rig.fly()
    rig.fleet.yaw[0] = math.pi / 2  # facing East
    rig.setpoint(3527, vx=7.0, frame=M.MAV_FRAME_BODY_NED)
    assert rig.fleet.v_cmd[0] == pytest.approx([0.0, 7.0], abs=1e-9)


def test_guided_setpoint_timeout_brakes_and_holds():
    rig = Rig()
    rig.fly()
    rig.setpoint(3527, vx=10.0)
    rig.run(2.5)
    assert rig.fleet.motion[0] == VEL
    rig.run(1.0)  # GUID_TIMEOUT = 3 s
    assert rig.fleet.motion[0] == HOLD
    assert rig.v.mode.name == "GUIDED"
    rig.run(5.0)
    assert rig.fleet.speed[0] < 0.05
    assert rig.v.counters["setpoint_timeouts"] == 1


def test_px4_offboard_loss_switches_to_hold():
    rig = Rig(PX4)
    for _ in range(3):
        rig.setpoint(3527, vx=0.0, vz=-2.0)
        rig.run(0.1)
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == 0
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    for _ in range(20):
        rig.setpoint(3527, vx=0.0, vz=-2.0)  # climb straight up
        rig.run(0.1)
    assert rig.v.flying and rig.fleet.alt[0] > 1.0
    rig.run(1.3)  # COM_OF_LOSS_T = 1 s
    assert rig.v.mode.name == "AUTO.LOITER"


def test_gcs_failsafe_triggers_rtl():
    rig = Rig(params={"FS_GCS_ENABLE": 1})
    rig.fly()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 4, 3)
    _stamp(hb)
    rig.v.handle(hb, rig.ch)
    rig.run(4.0)
    assert rig.v.mode.name == "GUIDED"
    rig.run(2.0)  # FS_GCS_TIMEOUT = 5 s
    assert rig.v.mode.name == "RTL"
    assert rig.v.gcs_failsafe


# ---------------------------------------------------------------------- params, streams
def test_params_list_read_set():
    rig = Rig()
    rig.v.handle(_stamped(M.MAVLink_param_request_list_message(1, 1)), rig.ch)
    values = rig.ch.of("PARAM_VALUE")
    names = {m.param_id for m in values}
    assert {"SYSID_THISMAV", "GUID_TIMEOUT", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT",
            "WPNAV_SPEED"} <= names
    assert all(m.param_count == len(values) for m in values)
    rig.ch.sent.clear()
    rig.v.handle(_stamped(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 1.5, 9)), rig.ch)
    assert rig.v.params.si("setpoint_timeout") == 1.5
    echoed = [m for m in rig.events[0] if m.get_type() == "PARAM_VALUE"]
    assert echoed[-1].param_value == 1.5
    rig.v.handle(_stamped(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 99.0, 9)), rig.ch)
    assert rig.v.params.si("setpoint_timeout") == 1.5  # out of range: refused
    rig.v.handle(_stamped(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", math.nan, 9)),
                 rig.ch)
    assert rig.v.params.si("setpoint_timeout") == 1.5
    rig.ch.sent.clear()
    rig.v.handle(_stamped(M.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1)),
                 rig.ch)
    assert rig.ch.of("PARAM_VALUE")[0].param_value == 1.0


def test_px4_int_params_are_bytewise():
    rig = Rig(PX4)
    rig.v.handle(_stamped(M.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID", -1)),
                 rig.ch)
    pv = rig.ch.of("PARAM_VALUE")[0]
    assert pv.param_type == M.MAV_PARAM_TYPE_INT32
    import struct
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1


def test_set_message_interval_and_unknown_message():
    rig = Rig()
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 200000) == 0
    assert rig.ch.streams.interval_us(gpi) == 200000
    assert rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == 0
    assert rig.ch.streams.interval_us(gpi) == -1
    assert rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0) == 0
    assert rig.ch.streams.interval_us(gpi) == 100000
    assert rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100000) == M.MAV_RESULT_FAILED
    assert rig.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    assert rig.command(M.MAV_CMD_REQUEST_MESSAGE, gpi) == 0
    assert rig.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_FAILED
    assert rig.command(31337) == M.MAV_RESULT_UNSUPPORTED


def test_stream_table_due_times():
    t = [0.0]
    st_ = StreamTable(0.0, None, lambda: t[0])
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    sent = 0
    while t[0] < 10.0 - 1e-9:
        t[0] += 0.02
        sent += st_.due(t[0]).count(gpi)
    assert sent == pytest.approx(100, abs=1)
    assert st_.set_group(M.MAV_DATA_STREAM_POSITION, 2.0, True)
    assert st_.interval_us(gpi) == 500000


def test_a_stream_s_schedule_does_not_depend_on_when_it_was_asked_for():
    """A rate set at any moment between two of its grid times (phase past a multiple of
    the interval: simulated clock only) starts at the same one, and setting the interval it already
    has keeps its schedule (lockstep flights stay bit for bit whichever step a
    SET_MESSAGE_INTERVAL lands in)."""
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    firsts = []
    for asked in (0.34, 0.38, 0.42):  # three steps between two grid times
        t = [asked]
        st_ = StreamTable(0.25, None, lambda t=t: t[0], defaults={})
        assert st_.set_interval(gpi, 100_000)
        while gpi not in st_.due(t[0]):
            t[0] = round(t[0] + 0.02, 9)
        firsts.append(t[0])
    assert firsts == [pytest.approx(0.44)] * 3  # due 0.425 (below), sent at step 0.44
    # ... the grid by hand: phase 0.25 of 0.1 s = 0.025 s past each tenth
    st_ = StreamTable(0.25, None, lambda: 0.33, defaults={})
    st_.set_interval(gpi, 100_000)
    assert st_.next_due[gpi] == pytest.approx(0.425)
    st_.clock = lambda: 0.5
    st_.set_interval(gpi, 100_000)  # the same interval: unchanged
    assert st_.next_due[gpi] == pytest.approx(0.425)
    st_.set_interval(gpi, 500_000)  # a new one: 0.125 past a multiple of 0.5 s
    assert st_.next_due[gpi] == pytest.approx(0.625)
    # the default 10 Hz (1/10 s) and a command's float32 100000 us are the same interval
    t = [0.0]
    st_ = StreamTable(0.25, None, lambda: t[0], defaults={gpi: 10.0})
    assert st_.next_due[gpi] == pytest.approx(0.025)
    t[0] = 0.5
    st_.set_interval(gpi, float(np.float32(100_000)))
    assert st_.next_due[gpi] == pytest.approx(0.025)


def _stamped(msg):
    _stamp(msg)
    return msg


# ---------------------------------------------------------------------- robustness
finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.sampled_from([0.0, 1e30, -1e30, math.nan, math.inf]))


@settings(max_examples=150, deadline=None)
@given(mask=st.integers(0, 0xFFFF), frame=st.sampled_from([1, 7, 8, 9, 0, 5, 12]),
       vals=st.lists(finite_or_not, min_size=6, max_size=6))
def test_random_setpoints_never_corrupt_the_state(mask, frame, vals):
    rig = _flying_rig()
    rig.setpoint(mask, *vals, frame=frame)
    rig.run(0.2)
    f = rig.fleet
    for arr in (f.pos, f.speed, f.yaw, f.alt, f.vz):
        assert np.isfinite(arr).all()
    assert f.speed[0] <= f.airframe.flock.v_max + 1e-9
    assert f.nonfinite_steps == 0


def _flying_rig() -> Rig:
    """A vehicle hovering at 5 m in GUIDED (set directly, to keep the test fast)."""
    rig = Rig()
    v = rig.v
    v.mode = ARDUPILOT.mode("GUIDED")
    v.armed = v.flying = True
    rig.fleet.alt[0] = 5.0
    v._hold()
    return rig


def test_slow_setpoint_from_hover_flies_slowly_then_fast_engages_the_paper_model():
    rig = Rig()
    rig.fly()
    for _ in range(8):
        rig.setpoint(3527, vx=2.0)
        rig.run(0.5)
    assert rig.fleet.speed[0] == pytest.approx(2.0, abs=0.05)  # multirotor-like below V_min
    for _ in range(8):
        rig.setpoint(3527, vx=12.0)
        rig.run(0.5)
    assert rig.fleet.speed[0] > 11.5
    for _ in range(4):
        rig.setpoint(3527, vx=0.0)
        rig.run(0.5)
    assert rig.fleet.speed[0] == pytest.approx(5.0)  # the paper's V_min holds in flight


def test_nan_in_unused_command_params_is_accepted():
    rig = Rig(PX4)
    nan = math.nan
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, nan, nan, nan, nan, nan, nan) == 0
    assert rig.command(M.MAV_CMD_DO_SET_MODE, 1, 4, nan) == 0
    assert rig.v.mode.name == "AUTO.LOITER"
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, nan) == M.MAV_RESULT_DENIED


def test_do_reposition_command_int_flies_to_the_point():
    rig = Rig()
    rig.fly(alt=10.0)
    lat, lon = rig.geo.to_latlon(np.array([30.0, -20.0]))
    msg = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                        M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan,
                                        int(round(float(lat) * 1e7)),
                                        int(round(float(lon) * 1e7)), 15.0)
    _stamp(msg)
    rig.v.handle(msg, rig.ch)
    assert rig.ch.of("COMMAND_ACK")[-1].result == 0
    assert rig.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0) == 0
    assert rig.v.params.values["WPNAV_SPEED"] == 400.0
    rig.run(20.0)
    assert rig.v.local_ned() == pytest.approx((30.0, -20.0, -15.0), abs=0.3)
    assert rig.v.mode.name == "GUIDED"


def test_set_position_target_global_int_position_and_velocity():
    rig = Rig(n=2)
    rig.fly(alt=10.0, vehicle=1)  # vehicle 2's home is 10 m East of the fleet origin
    lat, lon = rig.geo.to_latlon(np.array([25.0, 10.0]))
    msg = M.MAVLink_set_position_target_global_int_message(
        0, 2, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
        int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 12.0, 0, 0, 0, 0, 0, 0,
        0, 0)
    _stamp(msg)
    rig.vehicles[1].handle(msg, rig.ch)
    rig.run(15.0)
    assert rig.vehicles[1].local_ned() == pytest.approx((25.0, 0.0, -12.0), abs=0.3)
    # AMSL altitude frame, velocity only
    msg = M.MAVLink_set_position_target_global_int_message(
        0, 2, 1, M.MAV_FRAME_GLOBAL_INT, 3527, 0, 0, 0.0, 0.0, 8.0, 0.0, 0, 0, 0, 0, 0)
    _stamp(msg)
    rig.vehicles[1].handle(msg, rig.ch)
    assert rig.fleet.motion[1] == VEL and rig.fleet.v_cmd[1] == pytest.approx([0.0, 8.0])


def test_a_simulator_can_host_a_slice_of_a_scenario():
    """``--slice START:STOP`` (one simulator per link for fleets above 250 sysids): the
    scenario's vehicles START..STOP-1 at their own homes, sysids from 1; a bad slice is
    one line naming the flag."""
    import numpy as np

    from planner.scenario import load_scenario
    from sim.cli import build_parser, config_from_args
    from sim.errors import SimConfigError

    def cfg(*argv):
        return config_from_args(build_parser().parse_args([*argv, "--gcs", "none"]))

    whole = load_scenario("paper-49").initial_state(np.random.default_rng(0))[0]
    part = cfg("--scenario", "paper-49", "--slice", "10:20")
    assert part.count == 10
    np.testing.assert_array_equal(np.array(part.positions), whole[10:20])
    for bad in ("20:10", "0:50", "a:b", "5", "-1:3"):
        with pytest.raises(SimConfigError, match="--slice"):
            cfg("--scenario", "paper-49", f"--slice={bad}")
    with pytest.raises(SimConfigError, match="a --scenario"):
        cfg("--count", "5", "--slice", "0:3")
    big = cfg("--scenario", "paper-500", "--slice", "250:500")
    assert big.count == 250
    with pytest.raises(SimConfigError, match="at most 250"):
        cfg("--scenario", "paper-500", "--slice", "0:251")
