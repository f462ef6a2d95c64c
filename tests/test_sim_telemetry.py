"""Unit tests of telemetry encoding (units), geodesy and the batched physics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from planner.config import FlockConfig
from planner.dynamics import integrate
from planner.geo import EARTH_RADIUS, FlatEarth
from sim.modes import ARDUPILOT
from sim.physics import GROUND, HOLD, VEL, AirframeConfig, Fleet, contacts
from sim.telemetry import Telemetry
from sim.vehicle import Vehicle


def _rig(n=1, ne=(0.0, 0.0)):
    steps = [0]
    t = [0.0]
    fleet = Fleet(np.array([ne] * n, dtype=float))
    geo = FlatEarth(-35.0, 149.0)
    tel = Telemetry(fleet, geo, np.full(n, 500.0), lambda: steps[0], clock=lambda: t[0])
    out: list = []
    vs = [Vehicle(i, i + 1, fleet, ARDUPILOT, geo, 500.0, lambda: t[0], out.append,
                  ekf_delay=0.0, encode=tel.encode) for i in range(n)]
    return fleet, tel, vs, steps, t


def _roundtrip(msg):
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = M.MAVLink(None)
    out = parser.parse_buffer(msg.pack(mav))
    assert out and out[0].get_type() == msg.get_type()
    return out[0]


def test_flat_earth_roundtrip_and_scale():
    geo = FlatEarth(45.0, 7.0)
    lat, lon = geo.to_latlon(np.array([111.0, -222.0]))
    assert lat - 45.0 == pytest.approx(math.degrees(111.0 / EARTH_RADIUS))
    assert lon - 7.0 == pytest.approx(math.degrees(-222.0 / (EARTH_RADIUS * math.cos(
        math.radians(45.0)))))
    assert geo.to_ne(lat, lon) == pytest.approx([111.0, -222.0], abs=1e-6)


def test_global_position_int_units():
    fleet, tel, (v,), steps, t = _rig(ne=(100.0, 50.0))
    t[0] = 12.345
    fleet.pos[0] = [110.0, 40.0]  # 10 m North, 10 m West of home
    fleet.alt[0] = 20.0
    fleet.speed[0] = 10.0
    fleet.yaw[0] = math.radians(90.0)  # flying East
    fleet.vz[0] = 1.5  # climbing
    steps[0] += 1
    m = _roundtrip(tel.encode(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, v))
    lat, lon = FlatEarth(-35.0, 149.0).to_latlon(np.array([110.0, 40.0]))
    assert m.lat == round(float(lat) * 1e7) and m.lon == round(float(lon) * 1e7)
    assert m.alt == 520_000 and m.relative_alt == 20_000  # mm
    assert (m.vx, m.vy, m.vz) == (0, 1000, -150)  # cm/s, NED
    assert m.hdg == 9000  # cdeg
    assert m.time_boot_ms == 12345


def test_local_position_ned_is_relative_to_own_home():
    fleet, tel, vs, steps, t = _rig(n=2)
    fleet.home[1] = [30.0, 40.0]
    fleet.pos[1] = [35.0, 38.0]
    fleet.alt[1] = 7.0
    steps[0] += 1
    m = _roundtrip(tel.encode(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, vs[1]))
    assert (m.x, m.y, m.z) == pytest.approx((5.0, -2.0, -7.0))


def test_attitude_vfr_hud_gps_raw_units():
    fleet, tel, (v,), steps, t = _rig()
    fleet.speed[0] = 12.0
    fleet.yaw[0] = -math.pi / 2  # West
    fleet.yaw_rate[0] = 0.2
    fleet.alt[0] = 30.0
    steps[0] += 1
    a = _roundtrip(tel.encode(M.MAVLINK_MSG_ID_ATTITUDE, v))
    assert a.yaw == pytest.approx(-math.pi / 2)
    assert a.yawspeed == pytest.approx(0.2)
    assert a.roll == pytest.approx(math.atan2(12.0 * 0.2, 9.80665), rel=1e-5)
    h = _roundtrip(tel.encode(M.MAVLINK_MSG_ID_VFR_HUD, v))
    assert h.heading == 270 and h.groundspeed == pytest.approx(12.0)
    assert h.alt == pytest.approx(530.0)
    g = _roundtrip(tel.encode(M.MAVLINK_MSG_ID_GPS_RAW_INT, v))
    assert g.fix_type == 3 and g.vel == 1200 and g.cog == 27000 and g.alt == 530_000


def test_not_ready_vehicle_sends_no_local_position():
    fleet = Fleet(np.zeros((1, 2)))
    geo = FlatEarth(0.0, 0.0)
    tel = Telemetry(fleet, geo, np.zeros(1), lambda: 0)
    v = Vehicle(0, 1, fleet, ARDUPILOT, geo, 0.0, lambda: 0.0, lambda m: None,
                ekf_delay=5.0, encode=tel.encode)
    assert tel.encode(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, v) is None
    assert tel.encode(M.MAVLINK_MSG_ID_HOME_POSITION, v) is None
    assert tel.encode(M.MAVLINK_MSG_ID_GPS_RAW_INT, v).fix_type == M.GPS_FIX_TYPE_NO_FIX
    hb = tel.encode(M.MAVLINK_MSG_ID_HEARTBEAT, v)
    assert hb.system_status == M.MAV_STATE_BOOT and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_heartbeat_mode_and_armed_flag():
    fleet, tel, (v,), steps, t = _rig()
    v.mode = ARDUPILOT.mode("GUIDED")
    v.armed = True
    hb = _roundtrip(tel.encode(M.MAVLINK_MSG_ID_HEARTBEAT, v))
    assert hb.custom_mode == 4
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == M.MAV_STATE_ACTIVE and hb.type == M.MAV_TYPE_QUADROTOR


# ---------------------------------------------------------------------- physics
def _flying_fleet(n, speed=10.0, yaw=0.0, rate=50.0):
    fleet = Fleet(np.zeros((n, 2)), AirframeConfig(rate=rate))
    fleet.alt[:] = 10.0
    fleet.alt_cmd[:] = 10.0
    fleet.speed[:] = speed
    fleet.yaw[:] = yaw
    fleet.motion[:] = VEL
    return fleet


def test_ideal_airframe_follows_planner_dynamics():
    rng = np.random.default_rng(3)
    n = 7
    fleet = _flying_fleet(n)
    fleet.pos = rng.uniform(-50, 50, (n, 2))
    fleet.speed = rng.uniform(5, 15, n)
    fleet.yaw = rng.uniform(-np.pi, np.pi, n)
    cfg = FlockConfig()
    p, s, y = fleet.pos.copy(), fleet.speed.copy(), fleet.yaw.copy()
    for _ in range(6):  # six planner intervals with a new v* each
        vt = rng.uniform(-20, 20, (n, 2))
        fleet.v_cmd[:] = vt
        for _ in range(25):  # 0.5 s at 50 Hz
            fleet.step()
        # same zero-order hold, same RK4 step (0.02 s): identical to rounding
        p, s, y = integrate(p, s, y, vt, cfg.replace(substeps=25), duration=0.5)
        assert fleet.pos == pytest.approx(p, abs=1e-9)
        assert fleet.speed == pytest.approx(s, abs=1e-9)
        assert np.abs((fleet.yaw - y + np.pi) % (2 * np.pi) - np.pi).max() < 1e-9
    # and within 1 mm of the planner's own discretisation (10 sub-steps per 0.5 s)
    f2 = _flying_fleet(1, speed=8.0, yaw=0.3)
    f2.v_cmd[:] = [[3.0, 12.0]]
    for _ in range(25):
        f2.step()
    p10, s10, _ = integrate(np.zeros((1, 2)), np.array([8.0]), np.array([0.3]),
                            np.array([[3.0, 12.0]]), cfg)
    assert f2.pos == pytest.approx(p10, abs=1e-3)


def test_speed_limits_hold_while_flying_setpoints():
    fleet = _flying_fleet(3)
    fleet.v_cmd[:] = [[1e5, 0.0], [0.0, 0.0], [-3.0, 1.0]]
    for _ in range(500):
        fleet.step()
    assert (fleet.speed <= 15.0 + 1e-9).all() and (fleet.speed >= 5.0 - 1e-9).all()


def test_hold_brakes_to_zero_and_ground_does_not_move():
    fleet = _flying_fleet(2)
    fleet.motion[:] = [HOLD, GROUND]
    fleet.alt[1] = 0.0
    for _ in range(300):
        fleet.step()
    assert fleet.speed[0] < 1e-3
    assert fleet.pos[1] == pytest.approx([0.0, 0.0])


def test_contacts_pairs_and_obstacles():
    pos = np.array([[0.0, 0.0], [1.5, 0.0], [50.0, 0.0], [100.0, 3.0]])
    alt = np.full(4, 10.0)
    airborne = np.array([True, True, True, True])
    obstacles = np.array([[100.0, 0.0, 2.5]])
    pairs, obst, closest = contacts(pos, alt, airborne, 1.0, obstacles)
    assert pairs[0, 1] and pairs[1, 0] and pairs.sum() == 2 and closest == pytest.approx(1.5)
    assert obst[:, 0].tolist() == [False, False, False, True]
    alt[1] = 20.0  # vertical separation
    pairs, _, closest = contacts(pos, alt, airborne, 1.0, obstacles)
    assert not pairs.any() and closest == pytest.approx(math.hypot(1.5, 10.0))
    airborne[1:] = False  # one vehicle in the air: no pair
    assert contacts(pos, alt, airborne, 1.0, obstacles)[2] == math.inf


def test_fast_framing_is_bit_identical_to_pymavlink():
    from sim.wire import pack_fields

    fleet, tel, (v,), steps, t = _rig(ne=(3.0, 4.0))
    fleet.speed[0], fleet.yaw[0], fleet.alt[0], fleet.vz[0] = 7.0, 1.0, 12.0, -0.5
    t[0] = 3.21
    v.armed = True
    steps[0] += 1
    snap = tel.snapshot()
    for seq in (0, 17, 255):
        for msgid in tel.supported:
            out = tel.fields(msgid, v, snap)
            if out is None:
                continue
            cls, args = out
            a = M.MAVLink(None, srcSystem=9, srcComponent=1)
            b = M.MAVLink(None, srcSystem=9, srcComponent=1)
            a.seq = b.seq = seq
            assert pack_fields(cls, args, a) == cls(*args).pack(b), cls.__name__
