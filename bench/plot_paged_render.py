"""The paged path tracing plot beside BENCHMARKS.md, from bench_paged_render.py's JSON: a warm pass's time over
the resident render's (float four-wide trees, no pages) and over the same run's 100% pass (every page resident),
and the pages moved per pass, against the cache budget (share of the paged size).

    .venv/bin/python bench/plot_paged_render.py [--json docs/paged_render_cpu.json ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def plot(runs: dict[str, dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (slow_ax, own_ax, pages_ax) = plt.subplots(1, 3, figsize=(15, 3.8))
    for label, run in runs.items():
        defer = max((b.get("defer") or 0) for b in run["budgets"])  # (a --defer sweep: the tracer's own rows)
        rows = [b for b in run["budgets"] if (b.get("defer") or 0) == defer]
        shares = [100 * b["share"] for b in rows]
        slow_ax.plot(shares, [b["slowdown"] for b in rows], "o-", label=label)
        full = next((b["warm_s"] for b in rows if b["share"] == 1.0), None)
        if full:
            own_ax.plot(shares, [b["warm_s"] / full for b in rows], "o-", label=label)
        pages_ax.plot(shares, [b["pages_moved"] for b in rows], "o-", label=label)
    for ax in (slow_ax, own_ax):
        ax.axhline(3.0, color="grey", linestyle="--", label="goal at 0.5%: 3x")
    for ax, title in ((slow_ax, "warm pass / resident render (no pages)"),
                      (own_ax, "warm pass / its 100% pass (every page resident)"), (pages_ax, "pages moved a pass")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.invert_xaxis()
        ax.set_xlabel("cache budget, % of the paged size")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(png, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", nargs="+", default=[str(ROOT / "docs" / f"paged_render_{run}.json") for run in
                                                 ("h200_field_100m_session26", "h200_100m",
                                                  "h200_terrain_10m", "cpu_field_10m", "cpu_10m")])
    ap.add_argument("--png", default=str(ROOT / "paged_render.png"))
    args = ap.parse_args()
    runs = {}
    for path in args.json:
        run = json.loads(Path(path).read_text())
        stem = Path(path).stem  # (the card is in the file's name: the JSON knows only "cuda:0")
        device = next((card.upper() for card in ("h100", "h200") if card in stem), "CPU" if run["device"] == "cpu"
                      else run["device"])
        at = f" at {run['commit']}" if "commit" in run else ""
        runs[f"{run.get('scene', 'terrain')} {run['triangles'] / 1e6:.0f}M, {device}, {run['pixels']} px{at}"] = run
    plot(runs, Path(args.png))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
