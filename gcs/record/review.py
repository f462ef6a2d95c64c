"""``gcs review FILE.rrd [--screenshot PNG]``: a flight recording in the rerun viewer.

The file is checked first (:func:`check_recording`): a missing, truncated (no RRD
footer: its writer stopped before closing it) or non-rerun file is a
:class:`RecordingError`, one line naming it. Then

* **a window**: the viewer (``rerun``, from the rerun-sdk wheel) opens the file with the
  time cursor at the start of the flock phase (mission t = 0), playing. Without a display
  that cannot work: a :class:`ViewerError` says so and how to get a picture instead.
* **a screenshot** (``--screenshot PNG``): a headless viewer (``rerun --headless``, no
  display needed, a Vulkan driver is: Mesa's software one, Debian's
  ``mesa-vulkan-drivers``, will do) opens the file, puts the cursor at ``--at`` s of
  mission time (default: the middle of the flock phase), paused, and saves what it shows
  with its own screenshot call once two successive shots agree (the data loaded, the
  start-up notices gone). Without a Vulkan driver (:func:`vulkan_driver_present`: no
  driver manifest where the Vulkan loader looks) a :class:`ViewerError` says so in one
  line before any viewer starts.

Only :mod:`gcs.cli` exits; everything here raises.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import RecordingError, ViewerError

__all__ = ["FlightSpan", "check_recording", "vulkan_driver_present", "open_window",
           "screenshot", "main"]

ICD_DIRS = ("/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d", "/usr/share/vulkan/icd.d")
"""Where the Vulkan loader looks for driver manifests (ICD ``*.json`` files) on Linux,
besides the ``vulkan/icd.d`` directories under ``$XDG_CONFIG_HOME``, ``$XDG_CONFIG_DIRS``,
``$XDG_DATA_HOME`` and ``$XDG_DATA_DIRS``."""

NO_VULKAN = ("no Vulkan driver is installed (no driver manifest *.json in "
             "/usr/share/vulkan/icd.d, /etc/vulkan/icd.d or $VK_DRIVER_FILES / "
             "$VK_ICD_FILENAMES), and a headless viewer needs one: Debian's "
             "mesa-vulkan-drivers (apt-get install mesa-vulkan-drivers)")

NO_DISPLAY_HINT = ("for a picture without one: gcs review FILE.rrd --screenshot out.png "
                   "(a headless viewer; needs a Vulkan driver, e.g. Debian's "
                   "mesa-vulkan-drivers)")


@dataclass(frozen=True)
class FlightSpan:
    """The mission times a recording's map holds."""

    start: float
    """First ``flock/uavs`` sample, mission s (0: the flock phase's start)."""
    end: float
    """Last one, s."""

    @property
    def middle(self) -> float:
        return 0.5 * (self.start + self.end)


def check_recording(path: str | Path) -> FlightSpan | None:
    """Raise :class:`RecordingError` unless ``path`` is a complete rerun recording;
    return the span of its map data (None if it holds none, e.g. nobody flew)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(str(path), "no such file (expected a .rrd recording)")
    with open(path, "rb") as f:
        if f.read(4) != b"RRF2":
            raise RecordingError(str(path), "not a rerun recording (no RRF2 header)")
    from rerun.chunk import RrdReader
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(str(path))
            if any("footer" in str(w.message) for w in caught):  # before reading on
                raise RecordingError(str(path), "truncated (no RRD footer: its writer "
                                     "stopped before closing it); `rerun FILE` shows what "
                                     "it holds")
            recordings = reader.recordings()
        except RecordingError:
            raise
        except Exception as exc:  # rerun's decoder: RuntimeError, ValueError, ...
            raise RecordingError(str(path), "not a readable rerun recording: "
                                 f"{str(exc).splitlines()[0]}") from None
    if not recordings:
        raise RecordingError(str(path), "holds no recording")
    return _map_span(reader)


def _map_span(reader: Any) -> FlightSpan | None:
    lo, hi = float("inf"), float("-inf")
    for chunk in reader.stream().to_chunks():
        if str(chunk.entity_path) != "/flock/uavs":
            continue
        rb = chunk.to_record_batch()
        if "mission_time" not in rb.schema.names:
            continue
        for v in rb.column("mission_time").to_pylist():
            if v is not None:
                lo, hi = min(lo, v.total_seconds()), max(hi, v.total_seconds())
    return FlightSpan(lo, hi) if lo <= hi else None


def _has_manifest(entry: str | Path) -> bool:
    """``entry`` is a ``*.json`` file or a directory holding one."""
    p = Path(entry)
    if p.is_dir():
        return any(q.is_file() for q in p.glob("*.json"))
    return p.suffix == ".json" and p.is_file()


def _loader_dirs(env: dict[str, str]) -> list[str]:
    """The Vulkan loader's search directories for driver manifests, in its order."""
    home = env.get("HOME", "")
    config = [env.get("XDG_CONFIG_HOME") or (f"{home}/.config" if home else "")]
    config += (env.get("XDG_CONFIG_DIRS") or "/etc/xdg").split(os.pathsep)
    data = [env.get("XDG_DATA_HOME") or (f"{home}/.local/share" if home else "")]
    data += (env.get("XDG_DATA_DIRS") or "/usr/local/share:/usr/share").split(os.pathsep)
    dirs = [f"{d}/vulkan/icd.d" for d in config + data if d] + list(ICD_DIRS)
    return list(dict.fromkeys(dirs))  # in order, once each


def vulkan_driver_present(dirs: list[str | Path] | None = None,
                          env: dict[str, str] | None = None) -> bool:
    """Whether the Vulkan loader would find a driver manifest (an ICD ``*.json``).

    ``env`` (default ``os.environ``): ``VK_DRIVER_FILES`` or, failing it,
    ``VK_ICD_FILENAMES`` (paths joined by ``os.pathsep``, each a manifest or a directory of
    them) replace the search, as they do for the loader; ``VK_ADD_DRIVER_FILES`` adds to
    it. Otherwise ``dirs`` (default: the loader's directories, :data:`ICD_DIRS` and the
    XDG ones) are searched for ``*.json``. A manifest found says a driver is installed,
    not that it works (the viewer's own error says that)."""
    env = dict(os.environ) if env is None else env
    chosen = env.get("VK_DRIVER_FILES") or env.get("VK_ICD_FILENAMES")
    if chosen:
        entries: list[str | Path] = [e for e in chosen.split(os.pathsep) if e]
    else:
        entries = list(_loader_dirs(env) if dirs is None else dirs)
    entries += [e for e in env.get("VK_ADD_DRIVER_FILES", "").split(os.pathsep) if e]
    return any(_has_manifest(e) for e in entries)


def _rerun_exe() -> str:
    """The viewer binary itself (the ``rerun`` script on PATH is a Python wrapper that
    starts it as a child: ending the wrapper would leave the viewer running)."""
    with contextlib.suppress(ImportError):
        import rerun_cli
        exe = Path(rerun_cli.__file__).with_name("rerun")
        if exe.exists():
            return str(exe)
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _has_display() -> bool:
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class _Viewer:
    """A ``rerun`` viewer process we started (its output in a temporary file) and the
    SDK's control connection to it."""

    def __init__(self, args: list[str], timeout: float, hint: str = "") -> None:
        import rerun as rr
        self.port = _free_port()
        self.log = tempfile.TemporaryFile()
        env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "warn"))
        if not env.get("XDG_RUNTIME_DIR"):
            env["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="gcs-review-")
        cmd = [_rerun_exe(), "--port", str(self.port), "--hide-welcome-screen", *args]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log,
                                         stderr=subprocess.STDOUT, env=env,
                                         start_new_session=True)  # its own group: see close
        except OSError as exc:
            raise ViewerError(f"cannot start {cmd[0]}: {exc}") from None
        self.hint = hint
        """What to do when it cannot start (appended to the error)."""
        deadline = time.monotonic() + timeout  # a hang guard, not the expected wait
        while True:
            if self.proc.poll() is not None:
                why = self.why()
                self.close()
                raise ViewerError(f"cannot start: {why}")
            try:
                self.client = rr.Viewer(f"rerun+http://127.0.0.1:{self.port}/proxy")
                self.client.get_state()
                return
            except Exception as exc:  # not listening yet
                if time.monotonic() > deadline:
                    self.close()
                    raise ViewerError(f"no answer within {timeout:g} s: {exc}") from None
            time.sleep(0.2)

    def settle(self, timeout: float = 10.0) -> None:
        """After a failed call: give a viewer that is failing as it starts the time to exit
        (it may answer before its renderer fails), so :meth:`why` can say why."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout)

    def why(self) -> str:
        """Its last error line; if it has exited (it may answer before its renderer
        fails), its status and the hint."""
        if self.proc.poll() is None:
            return self.last_error()
        return f"exited with status {self.proc.returncode}: {self.last_error()}{self.hint}"

    def last_error(self) -> str:
        self.log.seek(0)
        lines = [ln.strip() for ln in self.log.read().decode(errors="replace").splitlines()
                 if ln.strip()]
        bad = [ln for ln in lines if "ERROR" in ln or "panicked" in ln or "rror:" in ln]
        text = (bad or lines or ["(no output)"])[-1]
        return text[-300:]

    def close(self) -> None:
        """End the viewer and anything it started (its process group)."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, sig)
            try:
                self.proc.wait(10.0)
                break
            except subprocess.TimeoutExpired:
                continue
        if not self.log.closed:
            self.log.close()


def open_window(path: Path, span: FlightSpan | None, timeout: float = 60.0) -> None:
    """The viewer in a window, on ``path``, the cursor at the flock phase's start."""
    if not _has_display():
        raise ViewerError("cannot open a window: no display (DISPLAY is not set); "
                          + NO_DISPLAY_HINT)
    viewer = _Viewer([], timeout)
    try:
        viewer.client.open(str(path.resolve()))
        viewer.client.set_time("mission_time", duration=span.start if span else 0.0,
                               play_state="playing")
    except Exception as exc:
        viewer.close()
        raise ViewerError(f"cannot show {path}: {str(exc).splitlines()[0]}") from None
    try:
        viewer.proc.wait()  # until the user closes the window
    finally:
        viewer.close()


def screenshot(path: Path, png: Path, span: FlightSpan | None, at: float | None = None,
               size: str = "1600x1000", timeout: float = 180.0) -> Path:
    """What a headless viewer shows of ``path`` at mission time ``at`` (default: the
    middle of the flock phase), saved to ``png``; without a Vulkan driver a one-line
    :class:`ViewerError` before any viewer starts."""
    if not vulkan_driver_present():
        raise ViewerError(NO_VULKAN)
    viewer = _Viewer(["--headless", "--window-size", size], timeout,
                     hint="; a headless viewer needs a Vulkan driver (Debian: "
                     "apt-get install mesa-vulkan-drivers)")
    try:
        return _shoot(viewer, path, png, span, at, timeout)
    finally:
        viewer.close()


def _shoot(viewer: _Viewer, path: Path, png: Path, span: FlightSpan | None, at: float | None,
           timeout: float) -> Path:
    t = at if at is not None else (span.middle if span else 0.0)
    try:
        viewer.client.open(str(path.resolve()))
        viewer.client.set_time("mission_time", duration=float(t), play_state="paused")
    except Exception as exc:
        viewer.settle()
        raise ViewerError(f"cannot show {path}: {str(exc).splitlines()[0]}; "
                          f"{viewer.why()}") from None
    png.parent.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + timeout
    with tempfile.TemporaryDirectory() as tmp:
        last = None
        for i in range(10_000):
            shot = Path(tmp) / f"{i}.png"
            try:
                viewer.client.save_screenshot(str(shot))
            except Exception as exc:
                viewer.settle()
                raise ViewerError(f"screenshot failed: {str(exc).splitlines()[0]}; "
                                  f"{viewer.why()}") from None
            data = shot.read_bytes()  # the first shot only starts the loading of chunks
            if (i >= 2 and data == last) or time.monotonic() > deadline:
                break
            last = data
            time.sleep(1.0)
        tmp_png = png.with_suffix(png.suffix + ".tmp")
        tmp_png.write_bytes(data)
        os.replace(tmp_png, png)
    return png


def main(argv: list[str]) -> int:
    """``gcs review FILE.rrd [--screenshot PNG [--at S] [--size WxH]]``; raises
    :class:`RecordingError` / :class:`ViewerError` (the CLI prints them, exit 2)."""
    import argparse

    class _Parser(argparse.ArgumentParser):
        def error(self, message: str) -> None:
            raise ValueError(message)
    p = _Parser(prog="gcs review", description="open a flight recording in the rerun viewer")
    p.add_argument("file", metavar="FILE.rrd")
    p.add_argument("--screenshot", metavar="PNG", help="save what a headless viewer shows "
                   "(no display needed) instead of opening a window")
    p.add_argument("--at", type=float, metavar="S", help="--screenshot: mission time, s "
                   "(default: the middle of the flock phase)")
    p.add_argument("--size", default="1600x1000", metavar="WxH",
                   help="--screenshot: viewer size in points (default 1600x1000)")
    args = p.parse_args(argv)
    path = Path(args.file)
    span = check_recording(path)
    if args.screenshot is None:
        open_window(path, span)
        return 0
    out = screenshot(path, Path(args.screenshot), span, args.at, args.size)
    print(f"gcs review: {out} ({path}, mission time "
          f"{args.at if args.at is not None else (span.middle if span else 0.0):.1f} s)")
    return 0
