"""Converged Lantern against converged Cycles on every reference scene: relMSE and mean FLIP (HDR), the table
BENCHMARKS.md carries. Lantern's images come from ``blend_scenes/render_references.py --engine LANTERN``
(out/converged/); Cycles' are the test references (tests/addon/references/, 4096 samples).

    .venv/bin/python blend_scenes/render_references.py --engine LANTERN --samples 1024
    .venv/bin/python bench/bench_converged.py

Both images keep some noise (Lantern's 1024 samples most): a relMSE near the scene's noise relMSE at 64
samples (the test's output) divided by 16 is noise, not disagreement.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from native.imageio import read_image  # noqa: E402

EPSILON = 0.01


def main() -> int:
    import flip_evaluator

    references = ROOT / "tests" / "addon" / "references"
    converged = ROOT / "out" / "converged"
    index = json.loads((converged / "references.json").read_text())
    cycles_index = json.loads((references / "references.json").read_text())
    rows = []
    for name in sorted(index):
        ours = read_image(converged / f"{name}.exr")[..., :3].astype(np.float64)
        theirs = read_image(references / f"{name}.exr")[..., :3].astype(np.float64)
        relmse = float(((ours - theirs) ** 2 / (theirs ** 2 + EPSILON)).mean())
        flip = float(flip_evaluator.evaluate(theirs.astype(np.float32), ours.astype(np.float32), "HDR",
                                             applyMagma=False)[1])
        rows.append((name, relmse, flip, float(ours.mean() / theirs.mean() - 1.0), index[name]["samples"],
                     index[name]["seconds"], cycles_index[name]["samples"], cycles_index[name]["seconds"]))
    print("| scene | relMSE | mean FLIP | mean (Lantern/Cycles - 1) | Lantern spp, s | Cycles spp, s |")
    print("|---|---|---|---|---|---|")
    for name, relmse, flip, gap, spp, seconds, cspp, cseconds in rows:
        print(f"| {name} | {relmse:.2e} | {flip:.4f} | {gap:+.2%} | {spp}, {seconds:.1f} | {cspp}, {cseconds:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
