"""The speed-against-error plot beside BENCHMARKS.md, from bench_speed_error.py's JSON: one panel per scene,
relMSE (solid) and mean FLIP (dashed, right axis) against wall-clock seconds, Lantern, Cycles and Mitsuba 3.

    .venv/bin/python bench/plot_speed_error.py [--json docs/speed_error.json] [--png speed_error.png]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COLORS = {"LANTERN": "tab:orange", "CYCLES": "tab:blue", "MITSUBA": "tab:green"}


def plot(results: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results["scenes"])
    columns = 5
    rows = math.ceil(len(names) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.0 * columns, 3.0 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        flip_ax = ax.twinx()
        for engine, entry in results["scenes"][name].items():
            if not isinstance(entry, dict) or "points" not in entry:
                continue
            seconds = [p[1] for p in entry["points"]]
            ax.loglog(seconds, [p[2] for p in entry["points"]], "-o", ms=3, color=COLORS[engine],
                      label=engine.title())
            flip_ax.semilogx(seconds, [p[3] for p in entry["points"]], "--", color=COLORS[engine], alpha=0.6)
        ax.set_title(name, fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
        ax.set_xlabel("seconds (whole F12)", fontsize=8)
        ax.set_ylabel("relMSE (solid)", fontsize=8)
        flip_ax.set_ylabel("mean FLIP (dashed)", fontsize=8)
        ax.tick_params(labelsize=7)
        flip_ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, marker="o", ms=3, label=e.title()) for e, c in COLORS.items()]
    figure.legend(handles=handles, loc="upper right", fontsize=10)
    figure.suptitle(f"Error against the Cycles reference vs wall-clock time, {results['machine']}, "
                    f"commit {results['commit']}, {results['date']}", fontsize=12)
    figure.tight_layout(rect=(0, 0, 1, 0.97))
    figure.savefig(png, dpi=80)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--json", type=Path, default=ROOT / "docs" / "speed_error.json")
    parser.add_argument("--png", type=Path, default=ROOT / "speed_error.png")
    args = parser.parse_args()
    plot(json.loads(args.json.read_text()), args.png)
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
