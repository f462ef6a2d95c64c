"""``python -m gcs.measure.overrun``: the bridge at real time beside CPU-bound processes.

Per load (0, 1, 2 busy processes this command starts itself: a Python busy loop that
ends itself after ``--hog-timeout`` wall s whatever happens, and is killed when the
flight ends) one flight ``gcs --sitl N --no-lockstep --quiet --json --no-record``
(``--no-lockstep`` only where ``gcs`` has it; real time is the default before it) at
speedup 1, one at a time, and one line each: the simulator's true closest pair (3-D,
every physics step) against D_II, its collisions, the degradations the bridge counted
(``overrun`` in its summary: caution and hold ticks, held vehicle-ticks, missed ticks),
the lateness of the sends, CTOHA and CTOYA.

```
python -m gcs.measure.overrun                          # paper-49, 49 vehicles, loads 0 1 2
python -m gcs.measure.overrun --loads 2 --gcs-arg=--no-overrun   # the same without the levels
python -m gcs.measure.overrun --count 5 --scenario paper-5 --loads 0   # a quick look
python -m gcs.measure.overrun --write docs/reliability.md        # block overrun
```

``--write PATH`` writes the table as the generated block ``overrun`` of PATH
(:func:`planner.docblocks.write_block`, stamped with the command and the commit). Every
figure in it is one wall-clock flight on whatever machine ran it (the closest pair too:
without lockstep the flight depends on the machine's timing), so the block is a sample,
never compared by a test (``tests/test_docs_figures.py`` checks it is there and stamped).

Only :func:`main` exits.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence

__all__ = ["BLOCK", "HEAD", "fly_loaded", "line", "main"]

BLOCK = "overrun"
"""The name of the generated block in docs/reliability.md (:mod:`planner.docblocks`)."""

HOG = ("import sys, time\nend = time.monotonic() + float(sys.argv[1])\n"
       "while time.monotonic() < end:\n    pass")
"""A busy process that ends itself after ``argv[1]`` wall s (no wrapper between it and
:func:`fly_loaded`, so killing it kills the loop: a ``timeout`` wrapper killed leaves its
child running)."""


def _has_lockstep() -> bool:
    """True when ``gcs`` knows ``--no-lockstep`` (lockstep is then the default)."""
    res = subprocess.run([sys.executable, "-m", "gcs", "--help"], capture_output=True,
                         text=True, timeout=120)
    return "--no-lockstep" in res.stdout


def fly_loaded(load: int, count: int, scenario: str, extra: Sequence[str] = (),
               timeout: float = 1800.0, hog_timeout: float = 2400.0,
               log: str | None = None) -> dict:
    """One real-time flight beside ``load`` busy processes; the bridge's JSON summary
    plus ``load``, ``exit``, ``wall_total_s``, ``loadavg`` and ``command``; the bridge's
    log (its warnings: every overrun and stale event) written to ``log`` if given."""
    cmd = [sys.executable, "-m", "gcs", "--sitl", str(count), "--scenario", scenario,
           "--speedup", "1", "--quiet", "--json", "--no-record", *extra]
    if _has_lockstep():
        cmd.insert(5, "--no-lockstep")
    hogs: list[subprocess.Popen] = []
    t0 = time.monotonic()
    try:
        for _ in range(load):  # bounded in time even if this process is killed
            hogs.append(subprocess.Popen([sys.executable, "-c", HOG, f"{hog_timeout:g}"],
                                         stdin=subprocess.DEVNULL,
                                         stdout=subprocess.DEVNULL))
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if log:
            with open(log, "w") as f:
                f.write(res.stderr)
    finally:
        for h in hogs:
            h.kill()
            h.wait(10)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    out: dict = json.loads(lines[-1]) if lines else {}
    if not lines:
        out["error"] = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
    out.update(load=load, exit=res.returncode, wall_total_s=time.monotonic() - t0,
               loadavg=round(os.getloadavg()[0], 2),
               command=" ".join(["gcs", *cmd[3:]]))
    return out


def _f(x: object, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def line(s: dict, d_ii: float = 2.0) -> str:
    """One markdown row of a flight."""
    sim, ov = s.get("sim") or {}, s.get("overrun") or {}
    true = sim.get("min_distance_m")
    held = "-" if true is None else ("yes" if true >= d_ii else "NO")
    return (f"| {s['load']} | {s['exit']} | {_f(true)} | {held} | {_f(sim.get('collisions'))} | "
            f"{_f(ov.get('caution_ticks'))} | {_f(ov.get('hold_ticks'))} | "
            f"{_f(ov.get('held_vehicles'))} | {_f(s.get('missed_ticks'))} | "
            f"{_f(ov.get('late_ms_p99'), 1)} | {_f(ov.get('late_max_s'), 3)} | "
            f"{_f(ov.get('age_max_s'), 3)} | {_f(s.get('ctoha_s'), 1)} | "
            f"{_f(s.get('ctoya_s'), 1)} | {_f(sim.get('achieved_speedup'), 3)} | "
            f"{_f(s.get('clock_slip_s'), 2)} | {s['loadavg']} |")


HEAD = ("| busy processes | exit | true min pair m | >= D_II | sim collisions | caution ticks "
        "| hold ticks | held vehicle-ticks | missed ticks | late p99 ms | late max s | "
        "age max s | CTOHA s | CTOYA s | sim speedup | clock slip s | load avg |\n"
        + "|" + "---|" * 17)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m gcs.measure.overrun",
                                description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=49)
    p.add_argument("--scenario", default="paper-49")
    p.add_argument("--loads", type=int, nargs="+", default=[0, 1, 2],
                   help="busy processes beside each flight (default 0 1 2)")
    p.add_argument("--gcs-arg", action="append", default=[], help="extra gcs flag")
    p.add_argument("--hog-timeout", type=float, default=2400.0,
                   help="wall s after which a busy process is killed in any case")
    p.add_argument("--json", action="store_true", help="one JSON line per flight too")
    p.add_argument("--log-dir", help="write each flight's bridge log here "
                   "(overrun-load<N>.log)")
    p.add_argument("--write", metavar="PATH",
                   help=f"write the table as block '{BLOCK}' of PATH (docs/reliability.md)")
    args = p.parse_args(argv)
    if args.write and not os.path.isfile(args.write):
        p.error(f"--write {args.write}: no such file")
    if any(not 0 <= n <= 8 for n in args.loads):
        p.error("--loads: 0 to 8 busy processes")
    from planner.config import FlockConfig
    print(HEAD, flush=True)
    ok, lines, load_before = True, [], _load()
    for load in args.loads:
        s = fly_loaded(load, args.count, args.scenario, args.gcs_arg,
                       hog_timeout=args.hog_timeout,
                       log=os.path.join(args.log_dir, f"overrun-load{load}.log")
                       if args.log_dir else None)
        if args.json:
            print(json.dumps(s), file=sys.stderr, flush=True)
        lines.append(line(s, FlockConfig().d_ii))
        print(lines[-1], flush=True)
        true = (s.get("sim") or {}).get("min_distance_m")
        ok &= s["exit"] == 0 and true is not None and true >= FlockConfig().d_ii
    if args.write:
        from planner.docblocks import write_block
        body = (f"`{s['command']}` beside each count of busy processes, one flight each. "
                "**Every figure is one sample of a shared machine** (a wall-clock flight: "
                f"the closest pair too): {os.cpu_count()} cores, load average {load_before} "
                "before, and in the last column after each flight.\n\n"
                + "\n".join([HEAD, *lines]))
        write_block(args.write, BLOCK, body, " ".join(["python -m gcs.measure.overrun", *argv]))
    return 0 if ok else 1


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


if __name__ == "__main__":
    sys.exit(main())
