#!/usr/bin/env bash
# A short GPU window (after both staging calls of docs/GPU.md), in steps named by STEPS and run in that order,
# each under its own timeout, so a call of under 600 s holds the most urgent first and what it cut is known:
#   wide8      the eight-wide octant-ordered traversal (session 14) against the four-wide one, same rays, same run
#              (bench_traverse, dragon and dragon200k, grid_sah and hlbvh2 trees, with Warp's mesh_query_ray and a
#              register-cap sweep of the eight-wide kernel), then the GPU test of its hits against Embree
#   wide8_min  only the dragon's rows of the step above (grid_sah four- and eight-wide, Warp, caps 0 and 96 too)
#   render     the renderer's own path-tracing speed (bench_render: dragon, 1280x720, 4 spp passes, two bounces)
#              with four- and eight-wide trees, the path-tracing kernel uncapped (168 / 205 registers) and
#              capped at 128, each image's relMSE against the first; the first compile of each takes ~25 s
#   widths     session 15's level loop (small-node and split-choice launches no wider than their work, the split
#              sweep unrolled, the partition clearing the next level's bins) against .variants/w0 (a320761's
#              native/), alternated twice: HLBVH2 on the dragon at 15 and 11 cluster bits, direct and replayed
#              (the replay's top levels by the level loop)
#   binning    HLBVH2 and grid SAH build times, dragon and grid12m: .variants/bin0 (6e77c55, before), bin1
#              (1593350: bin adds nothing waits for), the working tree (and kept temporaries, reserved small-node
#              ids, runs of references binned and moved at once: BIN_RUN_REFS 1 / 8 / 32 and
#              PARTITION_RUN_REFS 1 / 8 alternated; the small-node builder's threads per SM, whose 2.5 KB
#              of local scratch each overflow L2 at 2048 a SM), same run
#   clustered  grid SAH with its top levels over coarse grid cells (grid_sah_clustered, session 11; its
#              coarse bits by size since session 12, and at 15, 18 and 21, the top tree past 15 by its own
#              level loop): GPU tests, then direct and replayed against grid_sah and hlbvh2 (dragon,
#              grid12m), then its kernels on grid12m under Nsight Compute
#   splits     bench_bvh on the rotated rooms (4K and 100K triangles) and dragon200k: grid_sah_split's splits
#              where they pay (session 13) against plain grid SAH, then .variants/s0 (a75dda7: the whole budget)
#   clustered_min  only grid12m's row of the step above (grid_sah, grid_sah_clustered by size and at 15 bits,
#              hlbvh2), for a window too short for the rest
#   sweeps     the SAH sweeps' left costs kept in the thread (working tree) against stored to global memory
#              between the bins' loads (.variants/c0 = 989403d's native/): bench_rebuild, hlbvh2 and grid_sah
#   handover   captured HLBVH2 builds (level-loop top levels, session 10's default) handing nodes of 4 / 8 / 16
#              / 32 clusters to one thread each, replayed and direct, dragon and grid12m (fewer rounds of the
#              replayed loop against longer one-thread chains)
#   grid_replay  grid SAH recorded and replayed (session 10: its overflow check deferred; the pool does not
#              capture it until this says right and faster): GPU tests, then bench_rebuild, dragon and grid12m
#   host       where a build's host time goes (bench/profile_host.py: Python's profiler over queued builds):
#              HLBVH2 on the dragon at 15 and 11 cluster bits, lbvh for comparison
#   copies     grid SAH's level loop binning into copies of each level's bins (BIN_COPIES 1 / 16 / 64 / 256,
#              alternated), then its adds direct or aggregated (LEVEL_DIRECT_BINS) with 1 or 64 copies,
#              dragon and grid12m: same trees, the top levels' atomics spread
#   pairs      HLBVH2's one block binning two references a thread at a time or one (ONE_BLOCK_BIN_PAIRS,
#              alternated), its bin adds direct or warp-aggregated (ONE_BLOCK_DIRECT_BINS), dragon and grid12m;
#              then the GPU test that direct adds build the same tree
#   small      the small-node builder with scratch fitted to sorted sweeps (512 B a thread) or the general
#              one (2.4 KB, all of it zero-filled by Warp), FITTED_SMALL_SCRATCH alternated, HLBVH2 and grid
#              SAH on the dragon and grid12m; then grid12m's small nodes at 128 to 2048 threads per SM
#   compare    the working tree's HLBVH2 and grid SAH (runs of references 1 and 8 alternated) against
#              .variants/bin1 (1593350), dragon and grid12m, same run
#   determinism  which subtrees HLBVH2's (15 and 11 cluster bits) and grid SAH's two GPU builds of the at-scale
#              mesh do not share (bench/compare_builds.py)
#   tests      the GPU tests of session 8's changes (captured rebuilds, kept temporaries, shading ranges,
#              instanced frames, the SAH sum), then the at-scale test
#   frames     refit frames stage by stage, .variants/f0 (6e77c55) against the working tree (shading ranges,
#              top level refit, SAH sum by thread shares), positions uploaded pinned or pageable
#   rebuilds   frames the policy rebuilds every time: direct builds against a replayed captured build
#   traverse   the traversal against .variants/t0 (before), t2 (before the empty slots' boxes), with Warp's
#              mesh_query_ray (about 4 minutes)
#   phases     the one block's cycles phase by phase (its own clock), host queueing against wall time
#   axes       the one block's axes swept in three threads or one (alternated in one process)
#   sorted     small nodes swept sorted or binned (HLBVH2's top levels, then grid SAH)
#   ncu        every kernel of one warm build under Nsight Compute: HLBVH2 dragon at 15 and 11 bits, direct
#              and replayed (the captured build's kernel nodes), grid SAH on grid12m
#   at_scale   the at-scale GPU test (302,642 triangles, every builder)
#   sweep      HLBVH2's hand-over sizes against cluster bits
#   replay     captured, replayed builds and page-locked uploads: GPU tests (HLBVH2's level-loop top levels,
#              a captured build's default since session 10, and the one block captured), then bench_rebuild
#              (HLBVH2 at 15, 11 and 13 cluster bits, top levels in one block or by the level loop, direct and
#              replayed, beside Warp's wp.Mesh build)
#   frames     refit frames stage by stage, uploads pinned or pageable (geometry.PINNED_UPLOADS)
#   before     the build before session 7's split (.variants/b7f), same card, same run
#   STEPS="traverse phases sorted ncu" bash bench/gpu_top_levels.sh
# (PYTHONPATH and LANTERN_SHARED_SCENES set as in docs/GPU.md). Everything printed also goes to $OUT/log.txt.
set -u
out="${OUT:-out/gpu}"
steps="${STEPS:-clustered splits sweeps handover grid_replay ncu host copies pairs small compare determinism tests frames rebuilds phases axes traverse sorted sweep replay before}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1
exec > >(tee -a "$out/log.txt") 2>&1
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv,noheader

step_binning() {
  timeout 150 python3 -m bench.sweep_small_tasks --device cuda --out "$out/binning" --scenes dragon,grid12m \
    --builders hlbvh2,grid_sah --sizes 8 --bin-run-refs 1,8,1,8,32 --partition-run-refs 1,8,1,8 \
    --small-threads 128,256,512,2048 2>&1 \
    | grep -v '^{' | grep -v "^scene" \
    | awk '!seen[$0]++'
  for v in bin0 bin1; do
    [ -d ".variants/$v" ] || continue
    echo "== .variants/$v"
    (cd ".variants/$v" && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 100 python3 -m bench.sweep_small_tasks \
      --device cuda --out "/tmp/$v" --scenes dragon,grid12m --builders hlbvh2,grid_sah --sizes 8 2>&1 \
      | grep -v '^{' | grep -v "^scene" | awk '!seen[$0]++')
  done
}
step_host() {
  for options in "" "--option cluster_bits=11"; do
    timeout 60 python3 -m bench.profile_host --scenes dragon --builder hlbvh2 $options \
      --out "$out/host${options//[ =-]/_}" 2>&1 | tail -31
  done
  timeout 40 python3 -m bench.profile_host --scenes dragon --builder lbvh --top 8 --out "$out/host_lbvh" 2>&1 | tail -19
}
step_copies() {
  timeout 150 python3 -m bench.sweep_small_tasks --device cuda --out "$out/copies" --scenes dragon,grid12m \
    --builders grid_sah --sizes 8 --bin-copies 1,16,64,256,1,64 --direct-bins 0,1,0,1 2>&1 \
    | grep -v '^{' | grep -v "^scene" | awk '!seen[$0]++'
}
step_pairs() {
  timeout 90 python3 -m bench.sweep_small_tasks --device cuda --out "$out/pairs" --scenes dragon,grid12m \
    --builders hlbvh2 --sizes 8 --one-block-pairs 0,1,0,1,0,1 --one-block-direct-bins 0,1,0,1,0,1 2>&1 \
    | grep "top levels binned\|top-level bin adds"
  timeout 60 python3 -m pytest tests/native/bvh/test_builders.py -q -m gpu -k direct_bins --tb=short \
    -p no:warnings 2>&1 | tail -2
}
step_small() {  # session 9's binning step timed out before grid12m's rows, where small nodes took 16 of 83 ms
  timeout 150 python3 -m bench.sweep_small_tasks --device cuda --out "$out/small" --scenes dragon,grid12m \
    --builders hlbvh2,grid_sah --sizes 8 --fitted-small-scratch 0,1,0,1 2>&1 | grep "small-node scratch"
  timeout 150 python3 -m bench.sweep_small_tasks --device cuda --out "$out/small" --scenes grid12m \
    --builders grid_sah --sizes 8 --small-threads 128,256,512,2048,256,2048 2>&1 | grep "small-builder"
}
step_compare() {
  timeout 140 python3 -m bench.sweep_small_tasks --device cuda --out "$out/compare" --scenes dragon,grid12m \
    --builders hlbvh2,grid_sah --sizes 8 --bin-run-refs 8,1 --partition-run-refs 8 2>&1 \
    | grep -v '^{' | grep -v "^scene" | awk '!seen[$0]++'
  [ -d .variants/bin1 ] || return
  echo "== .variants/bin1"
  (cd .variants/bin1 && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 110 python3 -m bench.sweep_small_tasks \
    --device cuda --out /tmp/bin1 --scenes dragon,grid12m --builders hlbvh2,grid_sah --sizes 8 2>&1 \
    | grep -v '^{' | grep -v "^scene" | awk '!seen[$0]++')
}
step_determinism() {  # HLBVH2's two GPU builds differ by 3e-6 in SAH: which subtrees differ?
  for bits in 15 11; do
    timeout 60 python3 -c "import native.bvh.hlbvh2 as h, sys; h.DEFAULT_CLUSTER_BITS = $bits; \
sys.argv = ['compare_builds', '--builder', 'hlbvh2', '--out', '$out/determinism_$bits']; \
import bench.compare_builds as c; c.main()" 2>&1 | tail -1
  done
  timeout 40 python3 -m bench.compare_builds --builder grid_sah --out "$out/determinism_grid_sah" 2>&1 | tail -1
}
step_tests() {
  timeout 150 python3 -m pytest tests/native/trace tests/native/bvh/test_builders.py tests/native/test_renderer.py \
    -q -m gpu -k "repeated_rebuilds or kept_build or shading_ranges or instanced or device_sah_cost or release or replayed" \
    --tb=short -p no:warnings > "$out/gpu_tests_session8.log" 2>&1
  grep -E "passed|failed|Error" "$out/gpu_tests_session8.log" | tail -5
  step_at_scale
}
step_rebuilds() {
  timeout 120 python3 -m bench.bench_frames --device cuda --scenes dragon200k,dragon --builders lbvh,hlbvh2 --frames 6 \
    --forced-rebuilds --out "$out" 2>&1 | grep -v '^{' | grep -A3 "rebuilt by the policy every time"
  timeout 60 python3 -m pytest tests/native/trace/test_traverse.py -q -m gpu -k "repeated_rebuilds" --tb=short \
    -p no:warnings 2>&1 | tail -2
}
step_traverse() {
  local versions=""
  for v in .variants/t0 .variants/t1 .variants/t2 . .variants/t0 .; do [ -d "$v" ] && versions="$versions$v,"; done
  timeout 270 python3 -m bench.bench_traverse --versions "$versions" --scenes dragon \
    --builders grid_sah --out "$out" 2>&1 | grep -v '^{' | tail -12
}
step_phases() {
  for options in "" "--option cluster_bits=11"; do
    timeout 45 python3 -m bench.one_block_phases --scenes dragon,grid12m $options --out "$out/phases${options//[ =-]/_}" \
      2>&1 | tail -21
  done
}
step_axes() {  # alternated in one process, so drift shows as disagreeing pairs
  timeout 60 python3 -m bench.sweep_small_tasks --device cuda --out "$out/axes" --scenes dragon,grid12m \
    --builders hlbvh2 --sizes 8 --parallel-axes 0,1,0,1 2>&1 | grep "axes swept"
}
step_sorted() {
  timeout 100 python3 -m bench.sweep_small_tasks --device cuda --out "$out/sorted_hlbvh2" --scenes dragon,grid12m \
    --builders hlbvh2 --sizes 8 --sorted-node-refs 0,8,0,8 2>&1 | grep "swept sorted"
  timeout 80 python3 -m bench.sweep_small_tasks --device cuda --out "$out/sorted_grid_sah" --scenes dragon200k,dragon \
    --builders grid_sah --sizes 32 --sorted-node-refs 0,8,0,8 2>&1 | grep "swept sorted"
}
step_ncu() {
  command -v ncu > /dev/null || { echo "no ncu"; return; }  # (its PC sampling is not available on the device)
  for options in "" "--option cluster_bits=11"; do
    timeout 50 ncu --profile-from-start off --metrics gpu__time_duration.sum --csv \
      python3 -m bench.ncu_build --scene dragon --builder hlbvh2 $options > /tmp/ncu.csv 2> /dev/null
    echo "== hlbvh2 dragon $options"
    python3 -m bench.ncu_table /tmp/ncu.csv | head -8
    cp /tmp/ncu.csv "$out/ncu_hlbvh2${options//[ =-]/_}.csv"
  done
  # the captured build the engine replays (level-loop top levels): which kernel nodes take its 1.5 ms
  for options in "" "--option cluster_bits=11"; do
    timeout 50 ncu --profile-from-start off --metrics gpu__time_duration.sum --csv \
      python3 -m bench.ncu_build --scene dragon --builder hlbvh2 --replayed $options > /tmp/ncu.csv 2> /dev/null
    echo "== hlbvh2 dragon replayed $options"
    python3 -m bench.ncu_table /tmp/ncu.csv | head -12
    cp /tmp/ncu.csv "$out/ncu_hlbvh2_replayed${options//[ =-]/_}.csv"
  done
  # grid SAH on 12.7M triangles, ten times HLBVH2's time there: which kernels
  timeout 90 ncu --profile-from-start off --metrics gpu__time_duration.sum --csv \
    python3 -m bench.ncu_build --scene grid12m --builder grid_sah > /tmp/ncu.csv 2> /dev/null
  echo "== grid_sah grid12m"
  python3 -m bench.ncu_table /tmp/ncu.csv | head -12
  cp /tmp/ncu.csv "$out/ncu_grid_sah_grid12m.csv"
}
step_at_scale() {
  timeout 70 python3 -m pytest tests/native/bvh/test_builders.py -q -m gpu -k at_scale -rs --tb=short -p no:warnings \
    > "$out/gpu_tests_at_scale.log" 2>&1
  grep -E "passed|failed|assert|SAH|Error" "$out/gpu_tests_at_scale.log" | tail -6
}
step_sweep() {
  timeout 120 python3 -m bench.sweep_small_tasks --device cuda --out "$out" --scenes dragon,grid12m \
    --builders hlbvh2 --sizes 4,8,16 --cluster-bits 9,11,13 2>&1 | grep -v '^{' > "$out/sweep_table.txt"
  grep -v "^scene" "$out/sweep_table.txt" | awk '!seen[$0]++'
}
step_clustered() {  # grid SAH with its top levels over coarse cells (grid_clusters.py): how fast, and right
  timeout 240 python3 -m bench.bench_rebuild --device cuda --scenes dragon,grid12m \
    --builders grid_sah,grid_sah_clustered,hlbvh2 --clustered-bits 15,18,21 --out "$out/clustered" 2>&1 \
    | grep -v "^{" | tail -14
  timeout 120 python3 -m pytest tests/native/bvh/test_grid_clusters.py tests/native/bvh/test_builders.py -q -m gpu \
    -k "clustered" --tb=short -p no:warnings 2>&1 | tail -4
  timeout 90 ncu --profile-from-start off --metrics gpu__time_duration.sum --csv \
    python3 -m bench.ncu_build --scene grid12m --builder grid_sah_clustered > /tmp/ncu.csv 2> /dev/null
  echo "== grid_sah_clustered grid12m"
  python3 -m bench.ncu_table /tmp/ncu.csv | head -14
  cp /tmp/ncu.csv "$out/ncu_grid_sah_clustered_grid12m.csv"
}
step_wide8() {  # the eight-wide traversal against the four-wide one and Warp (the 1.5x diffuse goal)
  timeout 240 python3 -m bench.bench_traverse --device cuda --scenes dragon,dragon200k \
    --builders grid_sah,grid_sah@wide8,hlbvh2@wide8 --out "$out/wide8" 2>&1 | grep -v "^ROW" | tail -8
  timeout 120 python3 -m pytest tests/native/trace/test_traverse.py -q -m gpu -k "eight_wide or wide8" --tb=short \
    -p no:warnings 2>&1 | tail -3
  timeout 150 python3 -m bench.bench_traverse --device cuda --scenes dragon --builders grid_sah@wide8 \
    --shapes 0x128x96,64x128x96,96x128x96 --out "$out/wide8_shapes" 2>&1 | grep -v "^ROW" | tail -6
}
step_render() {  # what a render pays per sample, by tree width and the path tracer's register cap
  timeout 330 python3 -m bench.bench_render --device cuda --scenes dragon --collapses sah,wide8 --caps 0,128 \
    --out "$out/render" 2>&1 | grep -v '^{' | tail -6
}
step_widths() {  # session 15's level loop (working tree) against the one before it (w0)
  for round in 1 2; do
    for v in . .variants/w0; do
      [ -d "$v" ] || continue
      echo "== $v (round $round)"
      (cd "$v" && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 100 python3 -m bench.bench_rebuild --device cuda \
        --scenes dragon --builders hlbvh2 --cluster-bits 11 --out "/tmp/widths_${round}_${v//[.\/]/_}" 2>&1 \
        | grep -v '^{' | tail -3)
    done
  done
}
step_wide8_min() {  # the one traversal number a short window must bring: both widths and Warp on the dragon
  timeout 300 python3 -m bench.bench_traverse --device cuda --scenes dragon --builders grid_sah,grid_sah@wide8 \
    --shapes 0x128x96,96x128x96 --out "$out/wide8_min" 2>&1 | grep -v "^ROW" | tail -8
}
step_clustered_min() {  # the one number a short window must bring: grid SAH, plain and clustered, on 12.7M
  timeout 200 python3 -m bench.bench_rebuild --device cuda --scenes grid12m \
    --builders grid_sah,grid_sah_clustered,hlbvh2 --clustered-bits 15 --out "$out/clustered_min" 2>&1 \
    | grep -v "^{" | tail -4
}
step_splits() {  # grid SAH with splits where they pay (session 13) against plain and .variants/s0's (a75dda7)
  timeout 150 python3 -m bench.bench_bvh --device cuda --scenes rooms,rooms100k,dragon200k --out "$out/splits" 2>&1 \
    | grep -v '^{' | grep -i "==\|grid_sah\|warp wp"
  [ -d .variants/s0 ] || return
  echo "== .variants/s0 (the whole budget spent)"
  (cd .variants/s0 && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 100 python3 -m bench.bench_bvh --device cuda \
    --scenes rooms100k,dragon200k --out /tmp/splits_s0 2>&1 | grep -v '^{' | grep "==\|grid_sah")
}
step_sweeps() {  # SAH sweeps with the left costs in the thread (working tree) or stored between loads (c0)
  for v in . .variants/c0; do
    [ -d "$v" ] || continue
    echo "== $v"
    (cd "$v" && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 150 python3 -m bench.bench_rebuild --device cuda \
      --scenes dragon,grid12m --builders hlbvh2,grid_sah --out "/tmp/sweeps_${v//[.\/]/_}" 2>&1 \
      | grep -v '^{' | tail -3)
  done
}
step_handover() {
  timeout 200 python3 -m bench.bench_rebuild --device cuda --scenes dragon,grid12m --builders hlbvh2 \
    --top-levels level_loop --hand-over 4,16,32 --out "$out/handover" 2>&1 | grep -v '^{' | tail -9
}
step_grid_replay() {
  timeout 90 python3 -m pytest tests/native/bvh/test_builders.py -q -m gpu \
    -k "grid_sah and (replayed or read_nothing_back or out_of_levels)" --tb=short -p no:warnings 2>&1 | tail -4
  timeout 200 python3 -m bench.bench_rebuild --device cuda --scenes dragon,grid12m --builders grid_sah,hlbvh2 \
    --out "$out/grid_replay" 2>&1 | grep -v '^{' | tail -3
}
step_replay() {  # replayed trees right again since the builds stopped copying from host memory?
  timeout 60 python3 -m pytest tests/native/bvh/test_builders.py tests/native/trace/test_traverse.py -q -m gpu \
    -k "replayed or page_locked or read_nothing_back" --tb=short -p no:warnings 2>&1 | tail -4
  timeout 200 python3 -m bench.bench_rebuild --device cuda --scenes dragon,grid12m --builders lbvh,hlbvh2 \
    --cluster-bits 11,13 --top-levels one_block,level_loop --out "$out" 2>&1 | grep -v '^{' | tail -13
}
step_frames() {
  timeout 90 python3 -m bench.bench_frames --device cuda --scenes dragon200k,dragon --builders hlbvh2 --frames 6 \
    --pinned 0,1 --out "$out" 2>&1 | grep -v '^{' | tail -6
  [ -d .variants/f0 ] || return
  echo "== before (6e77c55 native)"
  (cd .variants/f0 && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 90 python3 -m bench.bench_frames --device cuda \
    --scenes dragon200k,dragon --builders hlbvh2 --frames 6 --out /tmp/f0 2>&1 | grep -v '^{' | tail -4)
}
step_before() {
  [ -d .variants/b7f ] || return
  # (run from inside the variant: ``python -m`` puts the working directory first on sys.path, so from the
  # repository root ``native`` would be the working tree's whatever PYTHONPATH says)
  echo "== before (7f7bd19 native)"
  (cd .variants/b7f && PYTHONPATH="$PYTHONPATH:$OLDPWD" timeout 60 python3 -m bench.sweep_small_tasks --device cuda \
    --out /tmp/b7f --scenes dragon,grid12m --builders hlbvh2 --sizes 8 2>&1 | grep -v '^{' | grep -v "^scene" \
    | awk '!seen[$0]++')
}
for step in ${steps//,/ }; do
  echo "=== $step ($(date +%T))"
  "step_$step"
done
