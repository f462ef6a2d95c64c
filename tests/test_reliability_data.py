"""Data survives the bridge's end: the recording of a flight stopped by Ctrl-C
(SIGINT), SIGTERM or killed outright (SIGKILL, a crash) is readable by rerun and holds
the flight up to (nearly) the moment it stopped. Processes on 127.0.0.1, speedup 10."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import warnings

import pytest
from flight_files import short_scenario, wait_until


def recorded_mission_time(path: str, entity: str = "flock/uavs") -> tuple[float, int]:
    """(latest mission time of ``entity`` in the file, s; chunks read)."""
    from rerun.chunk import RrdReader
    latest, n = -1.0, 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a killed writer leaves no footer: a full scan
        for chunk in RrdReader(path).stream().to_chunks():
            n += 1
            if entity not in str(chunk.entity_path):
                continue
            rb = chunk.to_record_batch()
            if "mission_time" in rb.schema.names:
                vals = [v for v in rb.column("mission_time").to_pylist() if v is not None]
                if vals:
                    latest = max(latest, max(v.total_seconds() for v in vals))
    return latest, n


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_recording_survives_the_end_of_the_bridge(tmp_path, sig):
    scen = tmp_path / "short.toml"
    scen.write_text(short_scenario(60.0, 900.0, sine=False))
    rrd = tmp_path / "flight.rrd"
    env = dict(os.environ, FLOCKBRIDGE_STATE_DIR=str(tmp_path))
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "--sitl", "5", "--scenario", str(scen), "--speedup", "10",
         "--airborne", "--planner", "fixed", "--record", str(rrd), "--json", "--quiet"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)

    def recorded_so_far() -> float:
        """Mission s the file holds now (-1 before it holds any); the bridge must still fly."""
        assert proc.poll() is None, proc.communicate()[1]
        if not rrd.exists():
            return -1.0
        try:
            return recorded_mission_time(str(rrd))[0]
        except Exception:  # noqa: BLE001 - a message half written as it is read: not yet
            return -1.0

    try:
        # Some flocking, seen in the file itself: the recording reaches 15 mission s while
        # the bridge flies (in lockstep a busy machine only takes longer to get there).
        seen = wait_until(lambda: (t := recorded_so_far()) >= 15.0 and t, timeout=180.0,
                          step=0.2)
        assert seen, f"the recording never reached 15 mission s (at {recorded_so_far()} s)"
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        if sig == signal.SIGKILL:  # its simulator child is left behind: stop it
            import contextlib
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
    latest, chunks = recorded_mission_time(str(rrd))
    if sig == signal.SIGKILL:  # nothing said: what was flown is not known, only that it is
        assert proc.returncode == -signal.SIGKILL   # at least what the file held just before
        flown = seen                                 # the kill (docs: 14.0 of 15.0 s kept)
        assert latest >= seen >= 15.0, (latest, seen)
    else:
        assert proc.returncode == 1                       # interrupted, landed, written
        flown = json.loads(out.strip().splitlines()[-1])["mission_s"]  # its own last tick
        assert flown >= seen >= 15.0, (flown, seen)
        assert latest >= flown - 1.0, (latest, flown)
    assert chunks > 10
    print(f"{signal.Signals(sig).name}: recorded up to t = {latest:.1f} s of "
          f"{'at least ' if sig == signal.SIGKILL else ''}{flown:.1f} s flown ({chunks} chunks)")
