"""MAVLink 2 signing: key files, the simulator's signature gate, and an attacker
process on 127.0.0.1 that tries to arm, disarm, change mode and inject setpoints on a
signed fleet flown by the signed bridge (through a relay that captures the bridge's
frames for the replay attack)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from flight_files import wait_until
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs.mavlink.signing import SigningKeyError, enable_signing
from gcs.mavlink.signing import load_key as gcs_load_key
from sim.errors import SimConfigError
from sim.signing import SigningGate, signing_time
from sim.signing import load_key as sim_load_key
from sim.simulator import SimConfig, Simulator

KEY = bytes(range(32))
HOME = (-35.363261, 149.165230, 584.0)


def key_file(tmp_path: Path, data: bytes = KEY, mode: int = 0o600, name: str = "key") -> str:
    path = tmp_path / name
    path.write_bytes(data)
    os.chmod(path, mode)
    return str(path)


def signer(key: bytes | None, link_id: int = 0, ts: int | None = None) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_time() if ts is None else ts
    return mav


def decode(buf: bytes):
    p = M.MAVLink(None)
    p.robust_parsing = True
    return p.parse_buffer(buf)[0]


def arm(target: int = 1) -> M.MAVLink_command_long_message:
    return M.MAVLink_command_long_message(target, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                          1, 21196, 0, 0, 0, 0, 0)


# ---------------------------------------------------------------------- key files
@pytest.mark.parametrize("load", [sim_load_key, gcs_load_key])
def test_key_files_raw_and_hex_accepted_others_refused(tmp_path, load):
    raw = load(key_file(tmp_path, KEY, name="raw"))
    hexa = load(key_file(tmp_path, KEY.hex().encode() + b"\n", name="hex"))
    assert (getattr(raw, "key", raw), getattr(hexa, "key", hexa)) == (KEY, KEY)
    err = (SimConfigError, SigningKeyError)
    for name, data, mode in (("open", KEY, 0o644), ("group", KEY, 0o640),
                             ("short", KEY[:31], 0o600), ("nothex", b"zz" * 32, 0o600)):
        with pytest.raises(err) as exc:
            load(key_file(tmp_path, data, mode, name))
        assert name in str(exc.value) and KEY.hex() not in str(exc.value)
        assert "\n" not in str(exc.value)
    with pytest.raises(err):
        load(str(tmp_path / "missing"))


def test_key_never_in_reprs(tmp_path):
    cfg = SimConfig(gcs=None, signing_key=KEY)
    assert KEY.hex() not in repr(cfg) and repr(KEY) not in repr(cfg)
    sc = gcs_load_key(key_file(tmp_path))
    assert repr(KEY) not in repr(sc) and KEY.hex() not in repr(sc)
    assert repr(KEY) not in repr(Simulator(cfg).signing)


@pytest.mark.parametrize("cmd", [["-m", "sim", "--count", "1", "--gcs", "none",
                                  "--duration", "0.1"], ["-m", "gcs", "--sitl", "1"]])
def test_cli_refuses_a_readable_key_with_one_line_and_status_2(tmp_path, cmd):
    path = key_file(tmp_path, KEY, 0o644)
    res = subprocess.run([sys.executable, *cmd, "--signing-key", path], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and path in lines[0] and "644" in lines[0], res.stderr
    assert KEY.hex() not in res.stderr + res.stdout


# ---------------------------------------------------------------------- the gate
def test_gate_accepts_signed_rejects_unsigned_wrong_key_replay_and_stale():
    gate = SigningGate(KEY)
    good = signer(KEY)
    frames = [arm().pack(good) for _ in range(3)]
    assert all(gate.check(decode(f)) for f in frames)
    assert not gate.check(decode(frames[1]))                        # replay (older)
    assert not gate.check(decode(frames[2]))                        # replay (same)
    assert not gate.check(decode(arm().pack(signer(None))))        # unsigned
    assert not gate.check(decode(arm().pack(signer(bytes(32)))))   # wrong key
    old = signer(KEY, link_id=7, ts=signing_time() - 61 * 100_000)  # new stream, 61 s old
    assert not gate.check(decode(arm().pack(old)))
    assert gate.counters == {"accepted": 3, "unsigned": 1, "bad_signature": 1, "replayed": 3}


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    """pymavlink records a stream's timestamp before it checks the signature; the gate
    checks first, so a wrong-key frame far in the future changes nothing."""
    gate = SigningGate(KEY)
    assert gate.check(decode(arm().pack(signer(KEY))))
    forged = arm().pack(signer(bytes(32), ts=signing_time() + 10**12))
    assert not gate.check(decode(forged))
    assert gate.check(decode(arm().pack(signer(KEY))))


def test_simulator_obeys_only_signed_commands_in_process():
    sim = Simulator(SimConfig(count=1, gcs=None, ekf_delay=0.0, signing_key=KEY))
    v = sim.vehicles[0]
    link = object()
    chans = {1: type("C", (), {"vehicle": v, "mav": None})()}
    replies = []
    v_send = v.handle

    def handle(msg, ch):
        replies.append(msg.get_type())
        v_send(msg, ch)
    v.handle = handle
    for mav in (signer(None), signer(bytes(32))):
        sim._parse(link, ("127.0.0.1", 1), arm().pack(mav), chans)
    assert replies == [] and not v.armed
    assert sim.summary()["signing_unsigned"] == 1
    assert sim.summary()["signing_bad_signature"] == 1


def test_bridge_signs_every_frame_with_its_link_id_and_a_monotonic_timestamp():
    from gcs.mavlink.link import LinkManager
    from gcs.mavlink.signing import SigningConfig
    lm = LinkManager(["udpin:127.0.0.1:0", "udpout:127.0.0.1:9"], 255, lambda *a: None)
    enable_signing(lm, SigningConfig(KEY))
    gate = SigningGate(KEY)
    stamps = []
    for k, link in enumerate(lm.links):
        for _ in range(50):
            msg = decode(link.encode(arm()))
            buf = bytes(msg.get_msgbuf())
            assert gate.check(msg) and buf[-13] == k
            stamps.append(int.from_bytes(buf[-12:-6], "little"))
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
        stamps.clear()
    assert gate.counters["accepted"] == 100
    assert abs(lm.links[0].mav.signing.timestamp - signing_time()) < 10 * 100_000


# ---------------------------------------------------------------------- the attacker
SHORT = """name = "short"
t_max = {t_max}
ts = 0.5
obstacles = [[400.0, 40.0, 5.0]]
[start]
kind = "fixed"
positions = [[0.0, 0.0], [0.0, 10.0], [-10.0, 5.0]]
velocities = [[10.0, 0.0]]
[[phases]]
mode = "track"
dcore = {{ kind = "constant", deg = 0.0 }}
"""

ATTACKER = r'''
import socket, sys, time
from pymavlink.dialects.v20 import ardupilotmega as M
port, capture, seconds, n = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
bridge_port = int(sys.argv[5])
frames = [bytes.fromhex(x) for x in open(capture).read().split()]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
def mav(key):
    m = M.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        m.signing.secret_key = key; m.signing.sign_outgoing = True
        m.signing.timestamp = int((time.time() - 1420070400) * 1e5) + 10**9
    return m
def evil(t):
    return [M.MAVLink_command_long_message(t, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),  # disarm
            M.MAVLink_command_long_message(t, 1, 176, 0, 1, 9, 0, 0, 0, 0, 0),      # LAND
            M.MAVLink_set_mode_message(t, 1, 6),                                    # RTL
            M.MAVLink_command_long_message(t, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0),  # arm
            M.MAVLink_set_position_target_local_ned_message(                         # inject
                0, t, 1, 1, 3527, 0, 0, 0, -10.0, 0, 0, 0, 0, 0, 0, 0)]
sent = {"unsigned": 0, "wrong_key": 0, "replayed": 0, "spoofed": 0}
end = time.time() + seconds
unsigned, wrong = mav(None), mav(bytes(32))
def spoof(t):  # telemetry in vehicle t's name, to the bridge: far away, flying South
    m1 = M.MAVLink(None, srcSystem=t, srcComponent=1)
    m2 = M.MAVLink(None, srcSystem=t, srcComponent=1)
    m2.signing.secret_key = bytes(32); m2.signing.sign_outgoing = True
    m2.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    msgs = [M.MAVLink_heartbeat_message(2, 3, 89, 4, 4, 3),
            M.MAVLink_global_position_int_message(0, -353600000, 1491600000, 600000, 20000,
                                                  -1000, 0, 0, 0)]
    return [x.pack(m) for x in msgs for m in (m1, m2)]
while time.time() < end:
    for t in range(1, n + 1):
        for f in spoof(t):
            sock.sendto(f, ("127.0.0.1", bridge_port)); sent["spoofed"] += 1
    for t in range(1, n + 1):
        for msg in evil(t):
            sock.sendto(msg.pack(unsigned), ("127.0.0.1", port)); sent["unsigned"] += 1
            sock.sendto(msg.pack(wrong), ("127.0.0.1", port)); sent["wrong_key"] += 1
    for i, f in enumerate(frames):
        sock.sendto(f, ("127.0.0.1", port)); sent["replayed"] += 1
        if i % 25 == 24:
            time.sleep(0.002)  # a burst of 200 overflows a descheduled receiver's buffer
    time.sleep(0.05)
print(sent)
'''


class Relay(threading.Thread):
    """Forwards between the simulator (its shared port) and the bridge, captures the
    bridge's frames and watches the vehicles' HEARTBEATs and positions."""

    def __init__(self, sim_port: int, bridge_port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.sim_port, self.bridge_port = sim_port, bridge_port
        self.captured: list[bytes] = []
        self.flocking_at: float | None = None
        self.flocking_frame = 0
        """How many frames of the bridge's had been captured at its first setpoint."""
        self.beats: list[tuple[float, int, int, bool]] = []
        self.velocities: list[tuple[float, int, float, float]] = []
        self.stop = False
        self._up = M.MAVLink(None)
        self._up.robust_parsing = True
        self._down = M.MAVLink(None)
        self._down.robust_parsing = True

    def run(self) -> None:
        while not self.stop:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            now = time.monotonic()
            if addr[1] == self.sim_port:
                self.sock.sendto(data, ("127.0.0.1", self.bridge_port))
                for m in self._down.parse_buffer(data) or ():
                    if m.get_type() == "HEARTBEAT":
                        self.beats.append((now, m.get_srcSystem(), m.custom_mode,
                                           bool(m.base_mode & 128)))
                    elif m.get_type() == "GLOBAL_POSITION_INT":
                        self.velocities.append((now, m.get_srcSystem(), m.vx / 100, m.vy / 100))
            else:
                self.sock.sendto(data, ("127.0.0.1", self.sim_port))
                for m in self._up.parse_buffer(data) or ():
                    if m.get_type() == "BAD_DATA":
                        continue
                    self.captured.append(bytes(m.get_msgbuf()))
                    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and \
                            self.flocking_at is None:
                        self.flocking_frame = len(self.captured) - 1
                        self.flocking_at = now


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_attacker_on_loopback_cannot_command_a_signed_fleet(tmp_path):
    key = key_file(tmp_path)
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT.format(t_max=40.0))
    sim_port, bridge_port = free_port(), free_port()
    relay = Relay(sim_port, bridge_port)
    relay.start()
    speedup = "5"
    simp = subprocess.Popen(
        [sys.executable, "-m", "sim", "--home=" + ",".join(map(str, HOME)), "--scenario",
         str(scen), "--gcs", f"udp:127.0.0.1:{relay.port}", "--gcs-bind", str(sim_port),
         "--speedup", speedup, "--ekf-delay", "0.5", "--signing-key", key, "--stats"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    bridge = subprocess.Popen(
        [sys.executable, "-m", "gcs", "--connect", f"udpin:127.0.0.1:{bridge_port}",
         "--expect", "3", f"--origin={HOME[0]},{HOME[1]}", "--scenario", str(scen),
         "--speedup", speedup, "--alt", "5", "--planner", "fixed", "--signing-key", key,
         "--no-record", "--json", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    attack = None
    try:
        def flying() -> bool:
            assert bridge.poll() is None, bridge.stderr.read()
            return relay.flocking_at is not None

        assert wait_until(flying, 60), "the signed bridge never flew"
        # the frames to replay: 200 the bridge sent while flocking (setpoints among them)
        assert wait_until(lambda: len(relay.captured) - relay.flocking_frame >= 200, 60), \
            len(relay.captured) - relay.flocking_frame
        capture = tmp_path / "capture.hex"
        capture.write_text("\n".join(f.hex() for f in relay.captured[-200:]))
        a0 = time.monotonic()
        attack = subprocess.run([sys.executable, "-c", ATTACKER, str(sim_port), str(capture),
                                 "2.5", "3", str(bridge_port)], capture_output=True,
                                text=True, timeout=30)
        a1 = time.monotonic()
        sent = eval(attack.stdout.strip().splitlines()[-1])  # noqa: S307 (our own child)
        out, err = bridge.communicate(timeout=60)
    finally:
        for p in (bridge, simp):
            if p.poll() is None:
                p.terminate()
        relay.stop = True
    sim_out, _ = simp.communicate(timeout=10)
    stats = json.loads([ln for ln in sim_out.splitlines() if ln.startswith("{")][-1])
    summary = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    # the bridge flew the whole flight and landed every vehicle; nobody came near another
    assert bridge.returncode == 0, err
    assert summary["flew"] == [1, 2, 3] and summary["landed"] == [1, 2, 3]
    assert summary["min_distance_m"] > 2.0 and summary["collisions"] == 0
    # during the attack every vehicle stayed armed in GUIDED, flying North (no -10 m/s)
    window = [b for b in relay.beats if a0 <= b[0] <= a1 + 0.3]
    assert len({b[1] for b in window}) == 3
    assert all(b[2] == 4 and b[3] for b in window), window[:5]
    vel = [v for v in relay.velocities if a0 + 0.5 <= v[0] <= a1 + 0.3]
    assert vel and min(v[2] for v in vel) > 3.0
    # and the simulator counted every kind of rejected frame. Not a fraction of what was
    # sent: loopback UDP drops datagrams when the receiver is descheduled on a busy machine
    # (CI saw 94 % of the replays arrive), and a frame the kernel dropped is never seen.
    assert sent["unsigned"] > 100 and sent["wrong_key"] > 100 and sent["replayed"] > 100
    for kind in ("signing_unsigned", "signing_bad_signature", "signing_replayed"):
        assert stats[kind] > 100, (kind, stats, sent)
    assert stats["signing_accepted"] > 100
    # the bridge dropped every spoofed telemetry frame (unsigned or wrong key)
    rej = summary["signing"]
    assert sent["spoofed"] > 100 and rej["unsigned"] > 50 and rej["bad_signature"] > 50
    assert rej["accepted"] > 1000 and summary["link_losses"] == 0
    assert KEY.hex() not in out + err + sim_out
    print("signing attack:", sent, {k: v for k, v in stats.items() if k.startswith("signing")},
          "bridge", rej,
          f"min distance {summary['min_distance_m']:.2f} m")


# ---------------------------------------------------------------------- --allow-unsigned
def test_allow_unsigned_lets_unsigned_frames_through_but_never_from_a_signer():
    from gcs.mavlink.signing import SignatureCheck
    gate = SignatureCheck(KEY, allow_unsigned=True)
    assert gate.check(decode(arm().pack(signer(None))))             # unsigned: through
    assert not gate.check(decode(arm().pack(signer(bytes(32)))))   # wrong key: still out
    assert gate.check(decode(arm().pack(signer(KEY))))              # signed: checked, in
    assert not gate.check(decode(arm().pack(signer(None))))        # 255/190 signs now
    other = M.MAVLink(None, srcSystem=3, srcComponent=1)
    assert gate.check(decode(arm().pack(other)))                    # a system that never did
    assert gate.counters == {"accepted": 1, "unsigned": 1, "bad_signature": 1, "replayed": 0,
                             "unsigned_accepted": 2}
    strict = SignatureCheck(KEY)
    assert not strict.check(decode(arm().pack(signer(None))))
    assert "unsigned_accepted" not in strict.counters


def test_allow_unsigned_needs_a_key(capsys):
    from gcs.cli import main
    with pytest.raises(SystemExit) as exc:
        main(["--connect", "udpin:127.0.0.1:0", "--allow-unsigned", "--no-record", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "--allow-unsigned" in err[0], err


def test_a_signed_bridge_flies_vehicles_that_do_not_sign_with_allow_unsigned(tmp_path):
    """The vehicles have no key (they neither sign nor check); the bridge signs what it
    sends and, with --allow-unsigned, hears their unsigned telemetry."""
    from flight_files import short_scenario
    scen = tmp_path / "short.toml"
    scen.write_text(short_scenario(6.0))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--home=" + ",".join(map(str, HOME)), "--scenario",
         str(scen), "--gcs", f"udp:127.0.0.1:{port}", "--speedup", "5", "--airborne",
         "--stats"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        res = subprocess.run(
            [sys.executable, "-m", "gcs", "--connect", f"udpin:127.0.0.1:{port}", "--expect",
             "5", f"--origin={HOME[0]},{HOME[1]}", "--scenario", str(scen), "--speedup", "5",
             "--airborne", "--planner", "fixed", "--json", "--quiet", "--no-record",
             "--signing-key", key_file(tmp_path), "--allow-unsigned"],
            capture_output=True, text=True, timeout=120)
    finally:
        sim.terminate()
        sim.wait(10)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert res.returncode == 0 and lines, res.stderr
    s = json.loads(lines[-1])
    assert s["flew"] == [1, 2, 3, 4, 5] and s["landed"] == [1, 2, 3, 4, 5]
    assert s["signing"]["unsigned_accepted"] > 100 and s["signing"]["accepted"] == 0
    assert "accepting unsigned frames" in res.stderr
