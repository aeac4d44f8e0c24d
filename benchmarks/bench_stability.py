"""Benchmark: the STAF fit's stability sweep, stiffness and sparsity as axes (issue 36).

Usage::

    .venv/bin/python benchmarks/bench_stability.py [--out DIR] [--smoke]

Every point of :func:`pipeline.fit.stability.sweep_points` (the timescale x frames grid
at each onset position, then the share and noise axes around the centre; 5 seeds each)
is fitted in this process at 24 x 24 pixels and scored against the noise-free truth at
the frame times and extrapolated, against the budget of :mod:`pipeline.fit.stability`
(1.1 x the noise, or the best any phi could do where the data stop).

Writes to ``--out`` (default ``build/bench-stability``):

- ``stability.json``: every point, per parameter, its errors, budgets and masks;
- ``stability.md``: the table (the worst error-to-budget ratio per point over seeds,
  per parameter), the fit time, and every point over budget, named;
- ``stability.png``: the heat map, the worst ratio over the seeds at each timescale x
  frames, per parameter, onset position and place (at the frames, extrapolated).

``--compare BEFORE.json``: also ``comparison.md``, this run against an earlier one's
``stability.json`` (another checkout's fit, scored the same way): the counts over
budget, and per onset position and place the worst ratio over parameters and seeds,
timescale x frames, before -> after, then the share and noise axes.

``--smoke``: the centre's grid, one seed, 16 x 16 pixels (about a minute).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.core.params import PARAMETER_NAMES
from pipeline.core.synthetic import ONSET_POSITIONS
from pipeline.fit.stability import (
    AXES,
    CENTRE,
    budget_ratio,
    over_budget,
    score_point,
    sweep_points,
)


def _key(row) -> tuple:
    return (row["position"], row["timescale"], row["frames"], row["share"], row["noise"])


def _worst_by_point(rows, place: str | None = None) -> dict:
    """Per configuration (seeds pooled), per parameter: the worst error-to-budget ratio,
    at ``place`` (``"frames"`` or ``"extrapolated"``; default the worse of the two)."""
    places = (place,) if place else ("frames", "extrapolated")
    out = {}
    for row in rows:
        entry = out.setdefault(_key(row), {n: 0.0 for n in PARAMETER_NAMES})
        for name, p in row["parameters"].items():
            ratio = max(budget_ratio(p, where) for where in places)
            entry[name] = max(entry[name], ratio if p["finite"] else np.inf)
    return out


def write_table(path: Path, rows, seconds: float) -> None:
    worst = _worst_by_point(rows)
    fit_times = [r["seconds"] for r in rows]
    lines = ["# Stability sweep", "",
             f"{len(rows)} fits ({len(worst)} configurations x seeds) in {seconds:.0f} s; "
             f"fit time median {np.median(fit_times):.2f} s, max {max(fit_times):.2f} s.", "",
             "Worst error / budget over the seeds (budget: 1.1 x noise + 1e-3 of the peak "
             "+ what the best phi the frames allow misses; pipeline/fit/stability.py). Over "
             "1 is over budget.", "",
             "| position | timescale (frames) | frames | share | noise | "
             + " | ".join(PARAMETER_NAMES) + " |",
             "|---" * (5 + len(PARAMETER_NAMES)) + "|"]
    for key, ratios in sorted(worst.items()):
        position, timescale, frames, share, noise = key
        cells = " | ".join(f"**{r:.2f}**" if r > 1 else f"{r:.2f}" for r in ratios.values())
        lines.append(f"| {position} | {timescale:g} | {frames} | {share:g} | {noise:g} | "
                     f"{cells} |")
    over = over_budget(rows)
    lines += ["", f"## Over budget: {len(over)} of {len(rows) * len(PARAMETER_NAMES)} "
              "(point, parameter)", ""] + [f"- {line}" for line in over or ["none"]]
    path.write_text("\n".join(lines) + "\n")


def _counts(rows) -> dict:
    """(point, parameter) pairs over budget at each place, and fits that failed."""
    out = {"failed": sum("error" in r for r in rows), "frames": 0, "extrapolated": 0}
    for row in rows:
        if "error" in row:
            continue
        for p in row["parameters"].values():
            for place in ("frames", "extrapolated"):
                out[place] += budget_ratio(p, place) > 1 or not p["finite"]
    return out


def _cell(before: dict, after: dict, key) -> str:
    def one(worst):
        if key not in worst:
            return "-"
        r = max(worst[key].values())
        return f"**{r:.2f}**" if r > 1 else f"{r:.2f}"
    return f"{one(before)} -> {one(after)}"


def write_comparison(path: Path, before_rows, after_rows) -> None:
    """``comparison.md``: ``after_rows`` against ``before_rows`` (module docstring)."""
    pairs = len(after_rows) * len(PARAMETER_NAMES)
    b, a = _counts(before_rows), _counts(after_rows)
    lines = ["# Stability sweep: before -> after", "",
             "| | before | after |", "|---|---|---|",
             f"| fits that stopped with an error | {b['failed']} of {len(before_rows)} | "
             f"{a['failed']} of {len(after_rows)} |",
             f"| (point, parameter) over budget at the frames, of {pairs} | {b['frames']} | "
             f"{a['frames']} |",
             f"| over budget extrapolated, of {pairs} | {b['extrapolated']} | "
             f"{a['extrapolated']} |"]
    timescales, frames = AXES["timescale"], AXES["frames"]
    positions = sorted({r["position"] for r in after_rows})
    for position in positions:
        for place in ("frames", "extrapolated"):
            before, after = (_worst_by_point(rows, place) for rows in (before_rows, after_rows))
            lines += ["", f"{position}, {place}: worst error / budget over parameters and "
                      "seeds, before -> after (timescale across, frames down)", "",
                      "| frames | " + " | ".join(f"{t:g}" for t in timescales) + " |",
                      "|---" * (1 + len(timescales)) + "|"]
            for fr in frames:
                cells = [_cell(before, after, (position, t, fr, CENTRE["share"],
                                               CENTRE["noise"])) for t in timescales]
                lines.append(f"| {fr} | " + " | ".join(cells) + " |")
    lines += ["", f"share and noise (timescale {CENTRE['timescale']:g}, "
              f"{CENTRE['position']}, {CENTRE['frames']} frames)", "",
              "| axis | value | frames before -> after | extrapolated before -> after |",
              "|---|---|---|---|"]
    for axis in ("share", "noise"):
        for value in AXES[axis]:
            centre = {**CENTRE, axis: value}
            key = tuple(centre[n] for n in ("position", "timescale", "frames", "share",
                                            "noise"))
            cells = [_cell(*(_worst_by_point(rows, place) for rows in (before_rows,
                                                                        after_rows)), key)
                     for place in ("frames", "extrapolated")]
            lines.append(f"| {axis} | {value:g} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def write_heat_map(path: Path, rows, positions) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    timescales, frames = AXES["timescale"], AXES["frames"]
    panels = [(position, place) for position in positions
              for place in ("frames", "extrapolated")]
    fig, axes = plt.subplots(len(panels), len(PARAMETER_NAMES), squeeze=False,
                             figsize=(3.0 * len(PARAMETER_NAMES), 2.4 * len(panels)),
                             layout="constrained")
    for i, (position, place) in enumerate(panels):
        worst = _worst_by_point(rows, place)
        for k, name in enumerate(PARAMETER_NAMES):
            grid = np.full((len(frames), len(timescales)), np.nan)
            for (pos, ts, fr, share, noise), ratios in worst.items():
                if pos == position and (share, noise) == (CENTRE["share"], CENTRE["noise"]):
                    grid[frames.index(fr), timescales.index(ts)] = ratios[name]
            ax = axes[i][k]
            image = ax.imshow(np.log2(grid), cmap="RdYlGn_r", vmin=-3, vmax=3, origin="lower",
                              aspect="auto")
            ax.set_xticks(range(len(timescales)), [f"{t:g}" for t in timescales], fontsize=7)
            ax.set_yticks(range(len(frames)), [str(f) for f in frames], fontsize=7)
            for (y, x), v in np.ndenumerate(grid):
                if np.isfinite(v):  # 0: no pixel the fit calls identifiable, none scored
                    ax.text(x, y, f"{v:.1f}" if v else "none", ha="center", va="center",
                            fontsize=6)
            ax.set_title(f"{name}, onsets {position}, {place}", fontsize=8)
            if i == len(panels) - 1:
                ax.set_xlabel("timescale (frame intervals)", fontsize=7)
            if k == 0:
                ax.set_ylabel("frames", fontsize=7)
    fig.colorbar(image, ax=axes, shrink=0.5, label="log2(error / budget), worst seed")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/bench-stability"))
    parser.add_argument("--smoke", action="store_true",
                        help="the centre's grid, one seed, 16 x 16 pixels")
    parser.add_argument("--compare", type=Path, metavar="BEFORE.json",
                        help="an earlier run's stability.json: also write comparison.md")
    args = parser.parse_args(argv)
    before = None
    if args.compare:
        try:
            before = json.loads(args.compare.read_text())["rows"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            parser.error(f"--compare {args.compare}: not a stability.json ({exc})")
    if args.smoke:
        points, shape, positions = sweep_points(seeds=(0,)), (16, 16), ("between",)
    else:
        positions = ONSET_POSITIONS
        points, shape = sweep_points(seeds=range(5), positions=positions), (24, 24)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = [score_point(p, shape) for p in points]
    seconds = time.perf_counter() - start
    (args.out / "stability.json").write_text(json.dumps(
        {"shape": list(shape), "seconds": seconds, "rows": rows}, indent=1) + "\n")
    write_table(args.out / "stability.md", rows, seconds)
    write_heat_map(args.out / "stability.png", rows, positions)
    if before is not None:
        write_comparison(args.out / "comparison.md", before, rows)
    over = over_budget(rows)
    print(f"{len(rows)} fits in {seconds:.0f} s; over budget: {len(over)}")
    for line in over:
        print(" ", line)
    print(f"wrote {args.out / 'stability.json'}, {args.out / 'stability.md'}, "
          f"{args.out / 'stability.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
