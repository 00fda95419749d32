#!/usr/bin/env bash
# One short GPU window for HLBVH2's top levels and the traversal re-time (after both staging calls of
# docs/GPU.md): the at-scale GPU test with its report, the top-level sweep (hand-over sizes, block widths,
# cluster bits, one block against the level loop), a per-kernel hardware profile of the one block where
# Nsight Compute exists, and the float-node traversal against e7678af's (.variants/e76) on the dragon.
#   bash bench/gpu_top_levels.sh         (PYTHONPATH and LANTERN_SHARED_SCENES set as in docs/GPU.md)
set -u
out="${OUT:-out/gpu}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv,noheader
timeout 70 python3 -m pytest tests/native/bvh/test_builders.py -q -m gpu -k at_scale --tb=short -p no:warnings \
  > "$out/gpu_tests_at_scale.log" 2>&1
grep -E "passed|failed|assert|SAH|Error" "$out/gpu_tests_at_scale.log" | tail -12
timeout "${SWEEP_SECONDS:-200}" python3 -m bench.sweep_small_tasks --device cuda --out "$out" --scenes dragon,grid12m \
  --builders hlbvh2 --sizes 1,4,8,16 --one-block-threads 256,512,1024 --cluster-bits 9,11,13 2>&1 \
  | grep -v '^{' > "$out/sweep_table.txt"
grep -v "^scene" "$out/sweep_table.txt" | awk '!seen[$0]++'
if command -v ncu > /dev/null; then
  timeout 90 ncu --kernel-name regex:build_in_one_block --launch-skip 3 --launch-count 1 --section WarpStateStats \
    --section SchedulerStats --section LaunchStats python3 -m bench.sweep_small_tasks --device cuda --out /tmp/ncu \
    --scenes dragon --builders hlbvh2 --sizes 8 > "$out/ncu_one_block.txt" 2>&1
  grep -E "Stall|Warp Cycles|Issued|Registers|Duration|Eligible|ERR" "$out/ncu_one_block.txt" | head -30
else
  echo "no ncu on this machine"
fi
[ "${SKIP_TRAVERSE:-0}" = 1 ] || timeout "${TRAVERSE_SECONDS:-170}" python3 -m bench.bench_traverse \
  --versions ".,.variants/e76" --scenes dragon --builders hlbvh2,grid_sah --out "$out" 2>&1 | tail -14
