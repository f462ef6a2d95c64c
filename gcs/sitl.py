"""The built-in simulator (``flock-sim``) as a subprocess of the bridge: ``gcs --sitl N``.

The bridge binds its UDP port first and passes it to the simulator, so there is no port
race; the simulator runs :data:`SIM_PRIORITY` nice levels above the bridge where the
system allows, and :meth:`Sitl.stop` hands back its ``--stats``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from typing import Any

from .errors import SitlError

__all__ = ["Sitl", "DEFAULT_HOME", "SIM_PRIORITY"]

DEFAULT_HOME = (-35.363261, 149.165230, 584.0)
"""Fleet origin of ``--sitl`` (the simulator's default home, ArduPilot's CMAC)."""

SIM_PRIORITY = 10
"""Nice levels the built-in simulator runs above the bridge, where the system allows
(root, CAP_SYS_NICE): it stands in for vehicles with CPUs of their own, which a busy
ground station never starves; only the bridge should feel a busy machine."""


def _above_us() -> None:  # in the child, before exec
    with contextlib.suppress(OSError):
        os.nice(-SIM_PRIORITY)


class Sitl:
    """The built-in simulator as a subprocess (``python -m sim``)."""

    def __init__(self, n: int, gcs_port: int, scenario: Any, *, speedup: float = 1.0,
                 autopilot: str = "ardupilot", seed: int = 0, airborne: bool = False,
                 altitude: float = 20.0, sim_args: Sequence[str] = ()) -> None:
        """Start ``n`` vehicles sending to the bridge's UDP port ``gcs_port`` at
        ``speedup``: the scenario's own start where it has one for ``n`` (its fixed
        positions, or its random start drawn from ``seed``), else a grid; ``airborne`` at
        ``altitude`` m; ``sim_args``: more flock-sim arguments. Raises SitlError."""
        cmd = [sys.executable, "-m", "sim", "--gcs", f"udp:127.0.0.1:{gcs_port}",
               "--speedup", repr(speedup), "--autopilot", autopilot,
               "--home=" + ",".join(map(repr, DEFAULT_HOME))]
        if scenario.initial_positions is not None and scenario.n == n:
            cmd += ["--scenario", scenario.source]
        elif scenario.random_start is not None and scenario.n == n:
            # a random start (the train scenario's eq 16) drawn from --seed, as
            # flock-planner run --seed draws it: the same start offline and live
            cmd += ["--scenario", scenario.source, "--seed", str(seed)]
        else:
            cmd += ["--count", str(n)]
        if airborne:
            cmd += ["--airborne", "--airborne-alt", repr(altitude)]
        cmd += ["--stats", *sim_args]
        self.cmd = cmd
        self.stats: dict | None = None
        self.log = tempfile.TemporaryFile()
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log,
                                         stderr=subprocess.STDOUT, preexec_fn=_above_us)
        except OSError as exc:
            raise SitlError(f"cannot start: {exc}") from None

    def check(self) -> None:
        """Raise SitlError if the simulator has exited."""
        code = self.proc.poll()
        if code is not None:
            raise SitlError(f"exited with status {code}: {self.last_line()}")

    def last_line(self) -> str:
        self.log.seek(0)
        lines = [ln for ln in self.log.read().decode(errors="replace").splitlines() if ln]
        return lines[-1] if lines else "(no output)"

    def stop(self) -> dict | None:
        """Stop the simulator (SIGINT, then SIGKILL after 5 s); returns its --stats."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self.log.seek(0)
        for line in reversed(self.log.read().decode(errors="replace").splitlines()):
            if line.startswith("{"):
                with contextlib.suppress(ValueError):
                    self.stats = json.loads(line)
                break
        self.log.close()
        return self.stats
