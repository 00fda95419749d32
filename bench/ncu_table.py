"""ncu's CSV (``--csv --metrics gpu__time_duration.sum``) as a per-kernel table: launches, total and share
of the GPU time, biggest first (Warp's kernel names without their hash and suffix).

    python3 -m bench.ncu_table ncu.csv
"""

from __future__ import annotations

import csv
import re
import sys
from collections import defaultdict


def main() -> None:
    rows = [r for r in csv.DictReader(line for line in open(sys.argv[1]) if line.startswith('"'))]
    total = defaultdict(float)
    launches = defaultdict(int)
    for r in rows:
        if r.get("Metric Name") != "gpu__time_duration.sum":
            continue
        name = re.sub(r"_[0-9a-f]{8}_cuda_kernel_forward.*", "", r["Kernel Name"].split("(")[0])
        scale = {"nsecond": 1e-6, "usecond": 1e-3, "msecond": 1.0}.get(r["Metric Unit"], 1e-6)
        total[name] += float(r["Metric Value"].replace(",", "")) * scale
        launches[name] += 1
    whole = sum(total.values())
    print(f"kernel | launches | GPU ms | share   (all kernels: {whole:.3f} ms)")
    for name in sorted(total, key=total.get, reverse=True):
        print(f"{name} | {launches[name]} | {total[name]:.3f} | {100 * total[name] / whole:.1f}%")


if __name__ == "__main__":
    main()
