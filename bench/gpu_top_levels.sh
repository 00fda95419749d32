#!/usr/bin/env bash
# One short GPU window for HLBVH2's top levels (after both staging calls of docs/GPU.md), in two calls of
# under 600 s each on the warm machine:
#   PART=a bash bench/gpu_top_levels.sh   the open A/B questions first: the one block's cycles phase by phase
#                                         (its own clock), its axes swept in three threads or one, small nodes
#                                         swept sorted or binned, every kernel of one warm build under Nsight
#                                         Compute (about 5 minutes)
#   PART=b bash bench/gpu_top_levels.sh   the at-scale GPU test, the top-level sweep (hand-over sizes, cluster
#                                         bits, one block against the level loop), captured builds and pinned
#                                         uploads (GPU tests, then times), refit frames stage by stage, the
#                                         build before session 7's split when .variants/b7f is carried (about
#                                         8 minutes)
#   PART=t bash bench/gpu_top_levels.sh   the traversal before and after its 16-byte read-only node loads
#                                         (.variants/t0 = the commit before, .variants/t1 = loads only, the
#                                         working tree adds the slabs picked by the ray's signs; about 2 minutes)
# (PYTHONPATH and LANTERN_SHARED_SCENES set as in docs/GPU.md; PART unset runs a and b, for a longer limit.)
set -u
out="${OUT:-out/gpu}"
part="${PART:-ab}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv,noheader
if [[ "$part" == *t* ]]; then
  versions=""
  for v in .variants/t0 .variants/t1; do [ -d "$v" ] && versions="$versions$v,"; done
  timeout 240 python3 -m bench.bench_traverse --versions "${versions}.,${versions}." --scenes dragon \
    --builders grid_sah --out "$out" 2>&1 | grep -v '^{' | tail -12
fi
if [[ "$part" == *a* ]]; then
  for options in "" "--option cluster_bits=11"; do
    timeout 45 python3 -m bench.one_block_phases --scenes dragon,grid12m $options --out "$out/phases${options//[ =-]/_}" \
      2>&1 | tail -21
  done
  # Alternated in one process, so drift shows as disagreeing pairs.
  timeout 60 python3 -m bench.sweep_small_tasks --device cuda --out "$out/axes" --scenes dragon,grid12m \
    --builders hlbvh2 --sizes 8 --parallel-axes 0,1,0,1 2>&1 | grep "axes swept"
  timeout 100 python3 -m bench.sweep_small_tasks --device cuda --out "$out/sorted_hlbvh2" --scenes dragon,grid12m \
    --builders hlbvh2 --sizes 8 --sorted-node-refs 0,8,0,8 2>&1 | grep "swept sorted"
  timeout 80 python3 -m bench.sweep_small_tasks --device cuda --out "$out/sorted_grid_sah" --scenes dragon200k,dragon \
    --builders grid_sah --sizes 32 --sorted-node-refs 0,8,0,8 2>&1 | grep "swept sorted"
  if command -v ncu > /dev/null; then  # (its PC sampling, per source line, is not available on the device)
    for options in "" "--option cluster_bits=11"; do
      timeout 50 ncu --profile-from-start off --metrics gpu__time_duration.sum --csv \
        python3 -m bench.ncu_build --scene dragon --builder hlbvh2 $options > /tmp/ncu.csv 2> /dev/null
      echo "== hlbvh2 dragon $options"
      python3 -m bench.ncu_table /tmp/ncu.csv | head -8
      cp /tmp/ncu.csv "$out/ncu_hlbvh2${options//[ =-]/_}.csv"
    done
    # grid SAH on 12.7M triangles, ten times HLBVH2's time there: which kernels
    timeout 90 ncu --profile-from-start off --metrics gpu__time_duration.sum --csv \
      python3 -m bench.ncu_build --scene grid12m --builder grid_sah > /tmp/ncu.csv 2> /dev/null
    echo "== grid_sah grid12m"
    python3 -m bench.ncu_table /tmp/ncu.csv | head -12
    cp /tmp/ncu.csv "$out/ncu_grid_sah_grid12m.csv"
  fi
fi
if [[ "$part" == *b* ]]; then
  timeout 70 python3 -m pytest tests/native/bvh/test_builders.py -q -m gpu -k at_scale -rs --tb=short -p no:warnings \
    > "$out/gpu_tests_at_scale.log" 2>&1
  grep -E "passed|failed|assert|SAH|Error" "$out/gpu_tests_at_scale.log" | tail -6
  timeout 120 python3 -m bench.sweep_small_tasks --device cuda --out "$out" --scenes dragon,grid12m \
    --builders hlbvh2 --sizes 4,8,16 --cluster-bits 9,11,13 2>&1 | grep -v '^{' > "$out/sweep_table.txt"
  grep -v "^scene" "$out/sweep_table.txt" | awk '!seen[$0]++'
  # Captured, replayed builds (bvh/captured.py) against direct ones: replayed trees right again since the
  # builds stopped copying from host memory? (the GPU test, then the times)
  timeout 60 python3 -m pytest tests/native/bvh/test_builders.py tests/native/trace/test_traverse.py -q -m gpu \
    -k "replayed or page_locked" --tb=short -p no:warnings 2>&1 | tail -4
  timeout 90 python3 -m bench.bench_rebuild --device cuda --scenes dragon,grid12m --builders lbvh,hlbvh2 \
    --out "$out" 2>&1 | grep -v '^{' | tail -3
  # Refit frames stage by stage, and their positions uploaded pinned or pageable (geometry.PINNED_UPLOADS).
  timeout 90 python3 -m bench.bench_frames --device cuda --scenes dragon200k,dragon --builders hlbvh2 --frames 6 \
    --pinned 0,1,0,1 --out "$out" 2>&1 | grep -v '^{' | tail -6
  if [ -d .variants/b7f ]; then  # the build before the small nodes left the block, same card, same run
    # (run from inside the variant: ``python -m`` puts the working directory first on sys.path, so from the
    # repository root ``native`` would be the working tree's whatever PYTHONPATH says)
    echo "== before (7f7bd19 native)"
    (cd .variants/b7f && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 60 python3 -m bench.sweep_small_tasks --device cuda \
      --out /tmp/b7f --scenes dragon,grid12m --builders hlbvh2 --sizes 8 2>&1 | grep -v '^{' | grep -v "^scene" \
      | awk '!seen[$0]++')
  fi
fi
