#!/usr/bin/env bash
# Everything the GPU machine is needed for, in one call (after both staging calls of docs/GPU.md):
# GPU tests, a per-kernel profile of the builds, per-frame rebuilds and collapses, HLBVH2's hand-over sweep, the wide collapses side by side, the
# traversal versions side by side (when .variants/ was carried), the BVH/trace benchmark
# with Embree on the machine's CPU cores, and the film dump for the CPU/GPU image comparison. Writes logs
# and JSON under $OUT; prints the tables last.
#   bash bench/gpu_session.sh            (PYTHONPATH and LANTERN_SHARED_SCENES set as in docs/GPU.md)
set -u
out="${OUT:-out/gpu}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1
if [ "${GPU_SKIP_TESTS:-0}" != 1 ]; then
  # The test session 6's cut log left unexplained, first and with its report.
  timeout 60 python3 -m pytest tests/native/bvh/test_builders.py -q -m gpu -k at_scale --tb=short -p no:warnings \
    > "$out/gpu_tests_at_scale.log" 2>&1
  tail -3 "$out/gpu_tests_at_scale.log"
  timeout "${GPU_TEST_SECONDS:-240}" python3 -m pytest ${GPU_TESTS:-tests/native} -q -m gpu --tb=short -p no:warnings \
    > "$out/gpu_tests.log" 2>&1
  tail -3 "$out/gpu_tests.log"
  [ "${GPU_SKIP_FILM:-0}" = 1 ] || python3 -m bench.render_film --device cuda --out "$out/film_cuda.npy" > /dev/null 2>&1
fi
if [ "${GPU_SKIP_PROFILE:-0}" != 1 ]; then
  timeout "${GPU_PROFILE_SECONDS:-150}" python3 -m bench.profile_build --device cuda --warp-lbvh --out "$out" \
    --scenes "${GPU_PROFILE_SCENES:-dragon,grid12m}" --builders "${GPU_PROFILE_BUILDERS:-lbvh,hlbvh2,hlbvh2_queue,hlbvh2_4,grid_sah,grid_sah_split}" \
    2>&1 | tee "$out/profile_table.txt"
fi
if [ "${GPU_SKIP_REBUILD:-0}" != 1 ]; then
  # Per-frame rebuilds: builds and both wide collapses next to Warp's wp.Mesh build, same run.
  timeout "${GPU_REBUILD_SECONDS:-90}" python3 -m bench.bench_rebuild --device cuda --out "$out" \
    --scenes "${GPU_PROFILE_SCENES:-dragon,grid12m}" 2>&1 | grep -v '^{' | tee "$out/rebuild_table.txt"
fi
if [ "${GPU_SKIP_FRAMES:-0}" != 1 ]; then
  # An animated mesh's per-frame update through the geometry pool: refit frames against rebuilt frames.
  timeout "${GPU_FRAMES_SECONDS:-90}" python3 -m bench.bench_frames --device cuda --out "$out" \
    --scenes "${GPU_FRAMES_SCENES:-dragon200k,dragon}" --frames 8 2>&1 | grep -v '^{' | tee "$out/frames_table.txt"
fi
if [ "${GPU_SKIP_SWEEP:-0}" != 1 ]; then
  timeout "${GPU_SWEEP_SECONDS:-120}" python3 -m bench.sweep_small_tasks --device cuda --out "$out" \
    --scenes "${GPU_PROFILE_SCENES:-dragon,grid12m}" --sizes 1,2,4,8,16,32 \
    --small-threads "${GPU_SMALL_THREADS:-32,64,128,256,512,2048}" --one-block-sizes 2048,8192,32768 \
    --one-block-threads 128,256,512,1024 2>&1 | tee "$out/sweep_table.txt"
fi
if [ "${GPU_SKIP_BENCH:-0}" != 1 ]; then
  timeout "${GPU_BENCH_SECONDS:-330}" python3 -m bench.bench_bvh --device cuda --embree --out "$out" \
    --scenes "${GPU_BENCH_SCENES:-dragon200k,dragon,grid1m,grid12m}" 2>&1 | grep -v '^{' | tee "$out/bench_table.txt"
fi
if [ "${GPU_SKIP_COLLAPSE:-0}" != 1 ]; then
  # The wide collapse by the SAH against the greedy one: same trees, same rays, same run.
  timeout "${GPU_COLLAPSE_SECONDS:-120}" python3 -m bench.bench_traverse --versions . \
    --scenes "${GPU_VARIANT_SCENES:-dragon}" --out "$out/collapse" \
    --builders "${GPU_COLLAPSE_BUILDERS:-grid_sah,grid_sah@greedy,hlbvh2,hlbvh2@greedy,grid_sah_4,grid_sah_4@greedy}" \
    2>&1 | tee "$out/collapse_table.txt"
fi
if [ "${GPU_SKIP_VARIANTS:-0}" != 1 ]; then
  versions=.
  [ -d .variants ] && versions=".,$(ls -d .variants/* | paste -sd, -)"
  # The working tree first: a run cut short by its timeout still has the current version.
  timeout "${GPU_VARIANT_SECONDS:-200}" python3 -m bench.bench_traverse --versions "${versions}" \
    --scenes "${GPU_VARIANT_SCENES:-dragon}" --builders "${GPU_VARIANT_BUILDERS:-hlbvh2,grid_sah}" --out "$out" \
    --shapes "${GPU_VARIANT_SHAPES:-}" \
    2>&1 | tee "$out/traverse_table.txt"
fi
if [ -n "${OUT:-}" ] && [ "${GPU_PACK_OUT:-1}" = 1 ]; then
  # The device tool brings back at most 8 files from $OUT: everything goes back as one archive.
  tar czf /tmp/gpu_session_out.tgz -C "$out" . && rm -rf "${out:?}"/* && mv /tmp/gpu_session_out.tgz "$out/gpu_session.tgz"
fi
