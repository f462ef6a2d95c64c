"""``flock-planner reproduce``: the paper's Tables 2-3 and Figs 3-6 with our code.

Flies each scenario with MOPSO and with the network, prints our table beside the paper's,
draws the six panels of Figs 3-6 per flight (PNG, matplotlib) and writes a Markdown report.
With ``--perm-model`` it also measures how much each network depends on the order of the
UAVs in its input, and flies both networks on held-out random starts.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from .config import FlockConfig
from .docblocks import write_block
from .metrics import PAPER, Metrics, pair_distance_series, phase_settling, summarise
from .nn import NNWeights, encode_inputs
from .runner import RunResult, run
from .scenario import load_scenario
from .weights import MopsoWeights

__all__ = ["reproduce", "figure", "order_sensitivity", "write_report"]


def figure(result: RunResult, title: str, path: Path) -> None:
    """Six panels like the paper's Figs 3-6: trajectories, airspeed, yaw, distances,
    sum obj1, sum obj2."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = FlockConfig()
    t, n = result.t, result.positions.shape[1]
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    a = ax[0, 0]
    for q in result.obstacles:
        a.add_patch(plt.Circle((q[1], q[0]), q[2], color="0.3"))
        a.add_patch(plt.Circle((q[1], q[0]), q[2] + cfg.d_l, color="0.3", fill=False, ls=":"))
    a.plot(result.positions[:, :, 1], result.positions[:, :, 0], lw=0.8)
    a.set(xlabel="East (m)", ylabel="North (m)", title="(a) trajectories")
    a.set_aspect("equal", adjustable="datalim")
    ax[0, 1].plot(t, result.speed, lw=0.8)
    ax[0, 1].axhline(cfg.v_e_xy, color="k", ls="--", lw=0.8)
    ax[0, 1].set(xlabel="t (s)", ylabel="V_xy (m/s)", title="(b) horizontal airspeed")
    ax[0, 2].plot(t, np.degrees(result.yaw), lw=0.8)
    ax[0, 2].plot(t, np.degrees(result.delta.mean(axis=1)), color="k", ls="--", lw=0.8,
                  label="mean delta")
    ax[0, 2].set(xlabel="t (s)", ylabel="yaw (deg)", title="(c) yaw")
    ax[0, 2].legend(loc="best", fontsize=8)
    d = pair_distance_series(result.positions)
    if n <= 6:
        iu = np.triu_indices(n, 1)
        for i, j in zip(*iu, strict=True):
            ax[1, 0].plot(t, d[:, i, j], lw=0.8, label=f"RD{i + 1}{j + 1}")
        ax[1, 0].legend(fontsize=7, ncol=2)
    else:
        ax[1, 0].plot(t, d.reshape(len(t), -1).min(axis=1), lw=0.8, label="RD_min")
        ax[1, 0].legend(fontsize=8)
    ax[1, 0].axhline(cfg.d_ii, color="r", ls="--", lw=0.8)
    ax[1, 0].set(xlabel="t (s)", ylabel="distance (m)", title="(d) relative distances")
    ax[1, 1].plot(t[:-1], result.obj1.sum(axis=1), lw=0.8)
    ax[1, 1].set(xlabel="t (s)", ylabel="sum obj1", title="(e) sum obj1")
    ax[1, 2].plot(t[:-1], result.obj2.sum(axis=1), lw=0.8)
    ax[1, 2].set(xlabel="t (s)", ylabel="sum obj2", title="(f) sum obj2")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def order_sensitivity(planner: NNWeights, result: RunResult, rng: np.random.Generator,
                      perms: int = 20) -> float:
    """Mean |W(permuted flock) - W| over the flight's states, weights mapped back to the
    original order (0 for an order-invariant network). Uses the network's own input slots
    (the paper's fixed-order mode, N == k)."""
    model, k = planner.model, planner.model.k
    cfg = FlockConfig()
    efv = cfg.v_e_xy * np.stack([np.cos(result.delta), np.sin(result.delta)], -1)
    x = encode_inputs(result.positions, result.velocities, efv)[:, : 6 * k]
    base = model.forward(x).reshape(-1, k, k)
    diffs = []
    for _ in range(perms):
        p = rng.permutation(k)
        xp = x.reshape(-1, k, 6)[:, p].reshape(len(x), 6 * k)
        wp = model.forward(xp).reshape(-1, k, k)
        back = np.empty_like(wp)
        back[:, p[:, None], p[None, :]] = wp
        diffs.append(np.abs(back - base).mean())
    return float(np.mean(diffs))




def _fmt(x: float) -> str:
    return "never" if math.isinf(x) else f"{x:.1f}"


def _row(scen: str, name: str, m: Metrics) -> str:
    p = PAPER.get((scen, name))
    paper = (f"{p[0]:.1f} | {p[1]:.1f} | {p[2]:,.1f}" if p else "- | - | -")
    return (f"| {scen} | {name} | {_fmt(m.ctoha)} | {_fmt(m.ctoya)} | {m.tst:.2f} | "
            f"{m.min_distance:.2f} | {m.min_clearance:.2f} | {paper} |")


def _held_out(cfg: FlockConfig, planners) -> list[str]:
    """The held-out table: each network on the train scenario from seeds 1000-1009."""
    lines = ["", "## Held-out random starts (train scenario, seeds 1000-1009)", "",
             "| network | mean CTOHA s | mean CTOYA s | worst min distance m | "
             "pairs < D_II |", "|---|---|---|---|---|"]
    train = load_scenario("train")
    for pname, planner in planners:
        ms = [summarise(run(train, planner, cfg, np.random.default_rng(1000 + s)), cfg)
              for s in range(10)]
        finite = [m for m in ms if math.isfinite(m.ctoha)]
        lines.append(f"| {pname} | {np.mean([m.ctoha for m in finite]) if finite else 0:.1f}"
                     f" ({len(finite)}/10 converge) | "
                     f"{np.mean([m.ctoya for m in ms if math.isfinite(m.ctoya)] or [0]):.1f}"
                     f" | {min(m.min_distance for m in ms):.2f} | "
                     f"{sum(m.min_distance <= cfg.d_ii for m in ms)} |")
    return lines


def _phase_row(scen: str, name: str, phases) -> str:
    cells = []
    for p in list(phases)[:3]:
        cells += [f"{p.mode} {_fmt(p.speed_s)}" + (f" (+{p.speed_after:.1f})"
                                                   if math.isfinite(p.speed_s) else ""),
                  _fmt(p.yaw_s) + (f" (+{p.yaw_after:.1f})" if math.isfinite(p.yaw_s) else "")]
    cells += ["-"] * (6 - len(cells))
    return f"| {scen} | {name} | " + " | ".join(cells) + " |"


BLOCK = "offline"
"""The name of the generated block in the report (:mod:`planner.docblocks`)."""

TITLE = "# Results: the paper's Tables 2-3 with our code"
"""The report's first line when the command creates it."""


def write_report(out: Path, body: str, command: str, commit: str | None = None) -> None:
    """Write ``body`` as block ``offline`` of ``out`` under a stamp naming ``command`` and
    the commit (:func:`planner.docblocks.write_block`); the text outside the block is
    kept, and a new report starts with :data:`TITLE`."""
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(f"{TITLE}\n\n", encoding="utf-8")
    write_block(out, BLOCK, body, command, commit)


def _command(args: argparse.Namespace) -> str:
    """The ``flock-planner reproduce`` command line of ``args`` (the options given)."""
    words = ["flock-planner reproduce"]
    for flag, value in (("--model", args.model), ("--paper-model", args.paper_model),
                        ("--perm-model", args.perm_model)):
        if value:
            words.append(f"{flag} {value}")
    if args.seed != 0:
        words.append(f"--seed {args.seed}")
    if list(args.scenario) != ["paper-5", "paper-49"]:
        words.append("--scenario " + " ".join(args.scenario))
    if Path(args.out) != Path("docs/results.md"):
        words.append(f"--out {args.out}")
    return " ".join(words)


def reproduce(args: argparse.Namespace) -> int:
    """Run the reproduction and write the report; returns the exit status."""
    from .planners import LITERAL_MODEL, default_model_path, load_weights_planner

    cfg = FlockConfig()
    out = Path(args.out)
    figdir = out.parent / "figures"
    nn = load_weights_planner(args.model)
    paper = load_weights_planner(args.paper_model or str(default_model_path(LITERAL_MODEL)))
    literal = cfg.replace(c_s=0.0)  # MODEL.md's law as printed: no separation term
    planners = [("mopso", MopsoWeights(), cfg), ("nn", nn, cfg), ("nn-paper", paper, cfg),
                ("nn-literal", paper, literal)]
    perm = load_weights_planner(args.perm_model) if args.perm_model else None
    if perm is not None:
        planners.append(("nn-perm", perm, cfg))
    rows, runs, phase_rows = [], {}, []
    for scen_name in args.scenario:
        scen = load_scenario(scen_name)
        for pname, planner, pcfg in planners:
            started = time.perf_counter()
            result = run(scen, planner, pcfg.replace(ts=scen.ts), np.random.default_rng(args.seed))
            m = summarise(result, cfg)
            runs[(scen_name, pname)] = result
            rows.append(_row(scen_name, pname, m))
            phase_rows.append(_phase_row(scen_name, pname, phase_settling(
                result.t, result.speed, result.yaw, result.delta, scen.segments(), cfg)))
            figure(result, f"{scen_name}, {pname}", figdir / f"{scen_name}-{pname}.png")
            if not args.quiet:
                print(rows[-1], f"({time.perf_counter() - started:.1f} s)", flush=True)
    command = _command(args)
    lines = [f"Seed {args.seed}. `nn`: the default network "
             f"(`{args.model or 'shipped ' + default_model_path().name}`, docs/network.md); "
             f"`nn-paper`: the paper's pipeline as printed (`{LITERAL_MODEL}`: MODEL.md's "
             "labels, eq 17-18 layout, linear head). "
             f"Separation term on (c_s = {cfg.c_s:g} /s, d_s = {cfg.d_s:g} m) except in the "
             "`nn-literal` rows (the paper's network under MODEL.md's law as printed; "
             "docs/model.md, \"Separation\").",
             "",
             "| scenario | planner | CTOHA s | CTOYA s | TST s | min distance m | "
             "min clearance m | paper CTOHA | paper CTOYA | paper TST |",
             "|---|---|---|---|---|---|---|---|---|---|", *rows, "",
             "### Settling per part of the mission", "",
             "Earliest mission time from which every UAV stays within V^l (speed) or phi^l "
             "(yaw) until the part's end, and in brackets the time from the part's start "
             "(`planner.metrics.phase_settling`).", "",
             "| scenario | planner | " + " | ".join(
                 f"part {i + 1} speed | part {i + 1} yaw" for i in range(3)) + " |",
             "|---|---|" + "---|---|" * 3, *phase_rows, ""]
    for (scen_name, pname) in runs:
        lines.append(f"![{scen_name} {pname}](figures/{scen_name}-{pname}.png)")
    if perm is not None and ("paper-5", "nn") in runs:
        rng = np.random.default_rng(args.seed)
        base = runs[("paper-5", "nn")]
        lines += ["", "## Order of the UAVs in the input", "",
                  "Mean |W(permuted) - W| over the states of the paper-5 network flight, "
                  "20 random orders, weights mapped back (0 = order-invariant):", "",
                  f"- paper's network: {order_sensitivity(paper, base, rng):.4f}",
                  f"- permutation-augmented: {order_sensitivity(perm, base, rng):.4f}",
                  "- default (ego) network: 0 by construction (neighbours ordered by "
                  "distance)" if nn.model.layout == "ego" else
                  f"- default network: {order_sensitivity(nn, base, rng):.4f}"]
    lines += _held_out(cfg, [("nn", nn), ("nn-paper", paper)]
                       + ([("nn-perm", perm)] if perm is not None else []))
    write_report(out, "\n".join(lines), command)
    if not args.quiet:
        print(f"report written to {out}")
    return 0
