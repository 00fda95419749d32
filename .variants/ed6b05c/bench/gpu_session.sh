#!/usr/bin/env bash
# What the GPU machine is needed for, after both staging calls of docs/GPU.md, in parts named by PARTS
# (default all, in this order; each under its own timeout so one call of under 600 s holds what it names):
#   tests   the GPU tests (tests/native -m gpu: builds at scale, Embree agreement on the dragon, CPU/GPU images)
#   film    the Cornell box rendered on the GPU (film_cuda.npy) for the CPU/GPU image comparison
#   bench   python3 build.py bench --gpu's sections (BENCH_SECTIONS, default all of them)
# Everything printed also goes to $OUT/log.txt, and $OUT's files come back packed in $OUT/gpu_session.tgz.
#   PARTS="tests film" bash bench/gpu_session.sh     (PYTHONPATH and LANTERN_SHARED_SCENES as in docs/GPU.md)
set -u
out="${OUT:-out/gpu}"
mkdir -p "$out"
export PYTHONUNBUFFERED=1
exec > >(tee -a "$out/log.txt") 2>&1
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv,noheader
for part in ${PARTS:-tests film bench}; do
  echo "== $part"
  case "$part" in
    tests) timeout "${TEST_SECONDS:-300}" python3 -m pytest tests/native -q -m gpu --tb=short -p no:warnings 2>&1 | tail -15 ;;
    film)  timeout 120 python3 -m bench.render_film --device cuda --out "$out/film_cuda.npy" ;;
    bench) timeout "${BENCH_SECONDS:-480}" python3 -m bench.suite --gpu --out "$out" \
             ${BENCH_SECTIONS:+--sections "$BENCH_SECTIONS"} 2>&1 | grep -v '^\[' ;;
    *) echo "unknown part '$part' (tests, film, bench)" ;;
  esac
done
if [ -n "${OUT:-}" ]; then  # the device tool brings back at most 8 files from $OUT: one archive
  tar czf /tmp/gpu_session.tgz -C "$out" . && rm -rf "${out:?}"/* && mv /tmp/gpu_session.tgz "$out/gpu_session.tgz"
fi
