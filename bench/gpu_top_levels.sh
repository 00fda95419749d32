#!/usr/bin/env bash
# One short GPU window for HLBVH2's top levels (after both staging calls of docs/GPU.md): the at-scale GPU
# test, the one block's phases by its own clock, the top-level sweep (hand-over sizes, block widths, cluster bits, one block against the level loop),
# and, where Nsight Compute exists, every kernel of one warm HLBVH2 build with its GPU time.
#   bash bench/gpu_top_levels.sh         (PYTHONPATH and LANTERN_SHARED_SCENES set as in docs/GPU.md)
set -u
out="${OUT:-out/gpu}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv,noheader
git log --oneline -1 2>/dev/null
timeout 70 python3 -m pytest tests/native/bvh/test_builders.py -q -m gpu -k at_scale -rs --tb=short -p no:warnings \
  > "$out/gpu_tests_at_scale.log" 2>&1
grep -E "passed|failed|assert|SAH|Error" "$out/gpu_tests_at_scale.log" | tail -6
# The one block's cycles phase by phase (its own clock after each barrier), paper's and 11-bit clusters.
for options in "" "--option cluster_bits=11"; do
  timeout 60 python3 -m bench.one_block_phases --scenes dragon,grid12m $options --out "$out/phases${options//[ =-]/_}" \
    2>&1 | tail -17
done
if command -v ncu > /dev/null; then
  for options in "" "--option cluster_bits=11"; do
    timeout 60 ncu --profile-from-start off --metrics gpu__time_duration.sum --csv \
      python3 -m bench.ncu_build --scene dragon --builder hlbvh2 $options > /tmp/ncu.csv 2> /dev/null
    echo "== hlbvh2 dragon $options"
    python3 -m bench.ncu_table /tmp/ncu.csv | head -8
    cp /tmp/ncu.csv "$out/ncu_hlbvh2${options//[ =-]/_}.csv"
  done
  # Where the one block stalls, line by line (kept for reading, not printed).
  timeout 90 ncu --profile-from-start off --kernel-name regex:build_in_one_block --section SourceCounters \
    --section WarpStateStats --page source --print-source cuda --csv python3 -m bench.ncu_build --scene dragon \
    --builder hlbvh2 --lineinfo > "$out/ncu_one_block_source.csv" 2> "$out/ncu_one_block_source.err"
  wc -l "$out/ncu_one_block_source.csv" | head -1
fi
timeout "${SWEEP_SECONDS:-150}" python3 -m bench.sweep_small_tasks --device cuda --out "$out" \
  --scenes "${SWEEP_SCENES:-dragon,grid12m}" --builders hlbvh2 --sizes 2,4,8,16 --one-block-threads 256,512 \
  --cluster-bits 11 2>&1 | grep -v '^{' > "$out/sweep_table.txt"
grep -v "^scene" "$out/sweep_table.txt" | awk '!seen[$0]++'
# The one block's axes swept in three threads against one (grid_sah.PARALLEL_AXIS_SWEEPS), alternated.
timeout 60 python3 -m bench.sweep_small_tasks --device cuda --out "$out/axes" --scenes dragon,grid12m \
  --builders hlbvh2 --sizes 8 --parallel-axes 0,1,0,1 2>&1 | grep "axes swept" | awk '!seen[$0]++'
# Small nodes swept sorted against their bins (grid_sah.SORTED_NODE_REFS, written after session 7's window).
timeout 120 python3 -m bench.sweep_small_tasks --device cuda --out "$out/sorted" --scenes dragon,grid12m \
  --builders hlbvh2,grid_sah --sizes 8 --sorted-node-refs 0,8,0,8 2>&1 | grep "swept sorted" | awk '!seen[$0]++'
if [ -d .variants/b7f ]; then  # the build before the small nodes left the block, same card, same run
  # (run from inside the variant: ``python -m`` puts the working directory first on sys.path, so from the
  # repository root ``native`` would be the working tree's whatever PYTHONPATH says)
  echo "== before (7f7bd19 native)"
  (cd .variants/b7f && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 60 python3 -m bench.sweep_small_tasks --device cuda \
    --out /tmp/b7f --scenes dragon,grid12m --builders hlbvh2 --sizes 8 2>&1 | grep -v '^{' | grep -v "^scene" \
    | awk '!seen[$0]++')
fi
