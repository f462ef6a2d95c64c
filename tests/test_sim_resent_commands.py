"""Resent and duplicated commands: flock-sim answers them as ArduCopter 4.7 (GUIDED) and
PX4 1.15 do. Neither autopilot deduplicates (the COMMAND_LONG ``confirmation`` is never
read), so each resend is answered from the vehicle's state at that moment.

Sources, cited per test: ArduPilot master at 4.7.0-dev (paths from the repository root,
e.g. ArduCopter/takeoff.cpp) and PX4-Autopilot release/1.15 (src/modules/...).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as M
from test_sim_vehicle import HOME_AMSL, Rig

from sim.flight import ARDUCOPTER_LIFTOFF_S, PX4_SPOOLUP_S
from sim.modes import PX4
from sim.physics import GROUND, HOLD, TAKEOFF, VEL

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF_CMD = M.MAV_CMD_NAV_TAKEOFF
SET_MODE = M.MAV_CMD_DO_SET_MODE
QGC_LIKE = 0
"""A sender compid other than 190 (pymavlink's default): PX4 sends it no mode-reject text."""


def announced(mode):
    """flock-sim's own INFO text on a mode change (no refusal text)."""
    return [f"Mode {mode}"]


def send(rig, cmd, *params, compid=QGC_LIKE):
    """COMMAND_LONG ``cmd`` from (255, ``compid``); returns (result, new STATUSTEXTs)."""
    p = list(params) + [0.0] * (7 - len(params))
    msg = M.MAVLink_command_long_message(1, 1, cmd, 0, *p)
    msg.pack(M.MAVLink(None, srcSystem=255, srcComponent=compid))
    before = len(rig.texts())
    rig.ch.sent.clear()
    rig.v.handle(msg, rig.ch)
    acks = rig.ch.of("COMMAND_ACK")
    assert len(acks) == 1 and acks[0].command == cmd
    return acks[0].result, rig.texts()[before:]


def set_mode_message(rig, custom_mode, compid=QGC_LIKE):
    """The SET_MODE message; returns the COMMAND_ACKs it got."""
    msg = M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
    msg.pack(M.MAVLink(None, srcSystem=255, srcComponent=compid))
    rig.ch.sent.clear()
    rig.v.handle(msg, rig.ch)
    return rig.ch.of("COMMAND_ACK")


def landed_state(rig):
    """EXTENDED_SYS_STATE.landed_state as the telemetry encodes it."""
    return rig.tel.encode(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, rig.v).landed_state


def ardu_armed_in_guided():
    rig = Rig()
    assert send(rig, SET_MODE, 1, 4)[0] == 0
    assert send(rig, ARM, 1)[0] == 0
    return rig


def px4_armed():
    rig = Rig(PX4)
    assert send(rig, ARM, 1)[0] == 0
    return rig


# ---------------------------------------------------------------------- a. NAV_TAKEOFF
def test_ardupilot_takeoff_resent_before_liftoff_is_accepted_again():
    # ArduCopter/takeoff.cpp Mode::do_user_takeoff_U_m(): refuses only when
    # !copter.ap.land_complete; _AutoTakeoff::run() clears land_complete at lift-off.
    rig = ardu_armed_in_guided()
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, 10)[0] == M.MAV_RESULT_ACCEPTED
    rig.run(ARDUCOPTER_LIFTOFF_S - 0.3)  # still spooling up, on the ground
    assert rig.v.land_complete and rig.fleet.alt[0] == 0.0
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, 10) == (M.MAV_RESULT_ACCEPTED, [])
    rig.run(10.0 / 2.5 + 4)
    assert abs(rig.fleet.alt[0] - 10.0) < 0.2  # the re-set target is harmless


def test_ardupilot_takeoff_resent_after_liftoff_fails_with_no_text():
    # ArduCopter/takeoff.cpp Mode::do_user_takeoff_U_m(): "can't takeoff again!" ->
    # MAV_RESULT_FAILED, no gcs().send_text()
    rig = ardu_armed_in_guided()
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, 10)[0] == M.MAV_RESULT_ACCEPTED
    rig.run(ARDUCOPTER_LIFTOFF_S + 0.5)
    assert not rig.v.land_complete and rig.fleet.alt[0] > 0.0
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, 10) == (M.MAV_RESULT_FAILED, [])
    rig.run(8.0)  # hovering: still refused, still silent
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, 20) == (M.MAV_RESULT_FAILED, [])


def test_ardupilot_takeoff_refusals_send_no_text():
    # ArduCopter/takeoff.cpp Mode::do_user_takeoff_U_m(): not armed -> FAILED, no text
    rig = Rig()
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, 10) == (M.MAV_RESULT_FAILED, [])


def test_px4_takeoff_resent_while_climbing_and_hovering_is_accepted():
    # src/modules/commander/Commander.cpp handle_command() VEHICLE_CMD_NAV_TAKEOFF:
    # _user_mode_intention.change(AUTO_TAKEOFF) -> ACCEPTED; navigator/takeoff.cpp
    # Takeoff::on_active() re-sets the target; after it, Hold (COM_TAKEOFF_ACT).
    rig = px4_armed()
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, HOME_AMSL + 8.0)[0] == 0
    rig.run(PX4_SPOOLUP_S + 1.0)
    assert rig.fleet.motion[0] == TAKEOFF and rig.fleet.alt[0] > 0.0
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, HOME_AMSL + 8.0) == (0, [])
    rig.run(12.0)
    assert abs(rig.fleet.alt[0] - 8.0) < 0.2 and rig.v.mode.name == "AUTO.LOITER"
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, HOME_AMSL + 12.0) == (
        0, announced("AUTO.TAKEOFF"))
    assert rig.v.mode.name == "AUTO.TAKEOFF"
    rig.run(8.0)
    assert abs(rig.fleet.alt[0] - 12.0) < 0.2 and rig.v.mode.name == "AUTO.LOITER"


def test_px4_takeoff_below_the_vehicle_is_accepted_and_holds():
    # src/modules/navigator/takeoff.cpp Takeoff::set_takeoff_position():
    # mavlink_log_critical "Already higher than takeoff altitude" and keep the altitude
    rig = px4_armed()
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, HOME_AMSL + 8.0)[0] == 0
    rig.run(14.0)
    result, texts = send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, HOME_AMSL + 3.0)
    assert result == M.MAV_RESULT_ACCEPTED
    assert texts == ["Already higher than takeoff altitude\t", *announced("AUTO.TAKEOFF")]
    rig.run(3.0)
    assert abs(rig.fleet.alt[0] - 8.0) < 0.2 and rig.v.mode.name == "AUTO.LOITER"


def test_px4_takeoff_while_disarmed_is_accepted_and_waits_for_arming():
    # src/modules/commander/UserModeIntention.cpp change(): "Always allow mode change
    # while disarmed"; the vehicle waits in Takeoff until armed.
    rig = Rig(PX4)
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, HOME_AMSL + 5.0) == (
        0, announced("AUTO.TAKEOFF"))
    assert rig.v.mode.name == "AUTO.TAKEOFF" and rig.fleet.motion[0] == GROUND
    rig.run(2.0)
    assert rig.fleet.alt[0] == 0.0
    assert send(rig, ARM, 1)[0] == 0
    rig.run(PX4_SPOOLUP_S + 6.0)
    assert abs(rig.fleet.alt[0] - 5.0) < 0.2


# ---------------------------------------------------------------------- b. same mode
def test_ardupilot_guided_resent_mid_takeoff_changes_nothing():
    # ArduCopter/mode.cpp Copter::set_mode(): returns true early when
    # mode == flightmode->mode_number(); nothing is re-initialised.
    rig = ardu_armed_in_guided()
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, 10)[0] == 0
    rig.run(ARDUCOPTER_LIFTOFF_S + 1.0)
    assert 0.5 < rig.fleet.alt[0] < 5.0
    assert send(rig, SET_MODE, 1, 4) == (M.MAV_RESULT_ACCEPTED, [])
    assert set_mode_message(rig, 4) == []  # ArduCopter: no ACK to SET_MODE
    rig.run(8.0)
    assert abs(rig.fleet.alt[0] - 10.0) < 0.2


def test_guided_resent_keeps_a_velocity_setpoint():
    # ArduCopter/mode.cpp Copter::set_mode() same-mode early return; PX4 Commander.cpp
    # DO_SET_MODE: nav_state unchanged, the navigator does not re-activate the mode.
    rig = Rig()
    rig.fly()
    rig.setpoint(3527, vx=5.0)
    assert send(rig, SET_MODE, 1, 4) == (M.MAV_RESULT_ACCEPTED, [])
    assert rig.fleet.motion[0] == VEL
    assert list(rig.fleet.v_cmd[0]) == [5.0, 0.0]


# ---------------------------------------------------------------------- c. disarm
def test_disarm_during_the_spool_up_is_accepted():
    # ArduCopter/AP_Arming_Copter.cpp AP_Arming_Copter::disarm(): refused only when
    # !copter.ap.land_complete; PX4 Commander::disarm(): allowed while landed.
    for rig in (ardu_armed_in_guided(), px4_armed()):
        alt = 10.0 if rig.v.profile.name == "ardupilot" else HOME_AMSL + 10.0
        assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, alt)[0] == 0
        rig.run(0.4)
        assert send(rig, ARM, 0)[0] == M.MAV_RESULT_ACCEPTED
        assert not rig.v.armed and not rig.v.flying
        rig.run(2.0)
        assert rig.fleet.alt[0] == 0.0


def test_ardupilot_disarm_in_flight_fails_with_no_text():
    # ArduCopter/AP_Arming_Copter.cpp AP_Arming_Copter::disarm(): do_disarm_checks &&
    # method_is_GCS(method) && !land_complete -> return false, no text
    rig = Rig()
    rig.fly()
    assert send(rig, ARM, 0) == (M.MAV_RESULT_FAILED, [])
    assert rig.v.armed


def test_px4_disarm_in_flight_temporarily_rejected_not_landed():
    # src/modules/commander/Commander.cpp Commander::disarm():
    # mavlink_log_critical "Disarming denied: not landed"
    rig = px4_armed()
    assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, HOME_AMSL + 5.0)[0] == 0
    rig.run(PX4_SPOOLUP_S + 1.0)
    assert send(rig, ARM, 0) == (M.MAV_RESULT_TEMPORARILY_REJECTED,
                                 ["Disarming denied: not landed\t"])
    assert rig.v.armed


# ---------------------------------------------------------------------- d. arm twice
def test_arm_when_armed_and_disarm_when_disarmed_are_accepted_silently():
    # ArduPilot libraries/GCS_MAVLink/GCS_Common.cpp
    # handle_command_component_arm_disarm(): is_armed() -> ACCEPTED (and the disarm twin);
    # PX4 Commander::arm() / disarm(): TRANSITION_NOT_CHANGED -> ACCEPTED
    for rig in (Rig(), Rig(PX4)):
        assert send(rig, ARM, 0) == (M.MAV_RESULT_ACCEPTED, [])
        assert send(rig, ARM, 1)[0] == M.MAV_RESULT_ACCEPTED
        assert send(rig, ARM, 1) == (M.MAV_RESULT_ACCEPTED, [])
        assert rig.v.armed


# ---------------------------------------------------------------------- f. PX4 OFFBOARD
def test_px4_offboard_while_disarmed_is_accepted_without_a_stream():
    # src/modules/commander/UserModeIntention.cpp change(): always allowed while disarmed;
    # the offboard-loss failsafe acts only when armed.
    rig = Rig(PX4)
    assert send(rig, SET_MODE, 1, 6) == (M.MAV_RESULT_ACCEPTED, announced("OFFBOARD"))
    rig.run(3.0)
    assert rig.v.mode.name == "OFFBOARD"


def test_px4_offboard_armed_without_fresh_setpoint_rejected_silently():
    # HealthAndArmingChecks/checks/offboardCheck.cpp checkAndReport(): an
    # offboard_control_mode younger than COM_OF_LOSS_T (1.0 s); the reject text
    # (Commander.cpp printRejectMode()) only for compid 190, at most once a second.
    rig = px4_armed()
    assert send(rig, SET_MODE, 1, 6) == (M.MAV_RESULT_TEMPORARILY_REJECTED, [])
    rig.setpoint(vx=0.0)
    rig.run(1.2)  # older than COM_OF_LOSS_T
    assert send(rig, SET_MODE, 1, 6) == (M.MAV_RESULT_TEMPORARILY_REJECTED, [])
    text = ["Switching to OFFBOARD is currently not available\t"]
    assert send(rig, SET_MODE, 1, 6, compid=190) == (M.MAV_RESULT_TEMPORARILY_REJECTED, text)
    assert send(rig, SET_MODE, 1, 6, compid=190) == (M.MAV_RESULT_TEMPORARILY_REJECTED, [])
    rig.setpoint(vx=0.0)  # one fresh setpoint suffices
    assert send(rig, SET_MODE, 1, 6) == (M.MAV_RESULT_ACCEPTED, announced("OFFBOARD"))
    assert rig.v.mode.name == "OFFBOARD"


def test_px4_acks_the_set_mode_message_with_command_176():
    # src/modules/mavlink/mavlink_receiver.cpp handle_message_set_mode(): a DO_SET_MODE
    # vehicle_command, answered by Commander::answer_command()
    rig = px4_armed()
    acks = set_mode_message(rig, 6 << 16)  # OFFBOARD, no stream: rejected
    assert [(a.command, a.result) for a in acks] == [
        (176, M.MAV_RESULT_TEMPORARILY_REJECTED)]
    acks = set_mode_message(rig, (4 << 16) | (3 << 24))  # AUTO.LOITER, already in it
    assert [(a.command, a.result) for a in acks] == [(176, M.MAV_RESULT_ACCEPTED)]


# ---------------------------------------------------------------------- g. landed_state
def test_landed_state_on_ground_during_spool_up_then_takeoff_then_in_air():
    # ArduCopter/GCS_MAVLink_Copter.cpp landed_state(): land_complete -> ON_GROUND,
    # is_taking_off() -> TAKEOFF, else IN_AIR; PX4 mavlink/streams/EXTENDED_SYS_STATE.hpp:
    # landed -> ON_GROUND, a TAKEOFF setpoint in an auto mode -> TAKEOFF, else IN_AIR.
    for rig, alt in ((ardu_armed_in_guided(), 6.0), (px4_armed(), HOME_AMSL + 6.0)):
        assert send(rig, TAKEOFF_CMD, 0, 0, 0, 0, 0, 0, alt)[0] == 0
        states = []
        for _ in range(120):
            rig.run(0.1)
            states.append(landed_state(rig))
        runs = [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]]
        assert runs == [M.MAV_LANDED_STATE_ON_GROUND, M.MAV_LANDED_STATE_TAKEOFF,
                        M.MAV_LANDED_STATE_IN_AIR]
        # ON_GROUND for the spool-up: 1.0 s at 0.1 s samples, timers every 0.1 s
        assert states[:9] == [M.MAV_LANDED_STATE_ON_GROUND] * 9
        assert states[10] == M.MAV_LANDED_STATE_TAKEOFF
        assert rig.fleet.motion[0] == HOLD
