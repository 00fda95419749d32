#!/usr/bin/env bash
# Before and after on the GPU machine, one machine and one call: each tree variant (.variants/NAME, unpacked here
# with `git archive COMMIT native bench | tar -x -C .variants/NAME` and carried) renders the paged table from its
# own folder, after the two staging calls of docs/GPU.md.
#   bash bench/gpu_ab.sh NAME [NAME ...]
# TRIANGLES (10000000), BUDGETS ("1.0 0.005"), REPEATS (5) and EXTRA (e.g. --profile) set the rows; each variant's
# JSON lands in $OUT/NAME.
export PYTHONUNBUFFERED=1
for v in "$@"; do
  echo "== $v"
  (cd ".variants/$v" && PYTHONPATH=/tmp/gpu_site:$PWD timeout "${VARIANT_TIMEOUT:-150}" python3 -m bench.bench_paged_render \
     --device cuda --scene "${SCENE:-field}" --triangles "${TRIANGLES:-10000000}" --width 1024 --height 768 \
     --budgets ${BUDGETS:-1.0 0.005} --repeats "${REPEATS:-5}" ${EXTRA:-} --out "$OUT/$v" 2>&1 \
     | grep -v -i warning | grep -v 'quantized pages')
done
