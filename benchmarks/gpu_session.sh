#!/usr/bin/env bash
# Several gpu_runs.sh stages in one device call, each under its own time limit, so that one call's
# slot (10 minutes) is used fully and a stage that overruns still leaves the others' results:
#   bash benchmarks/gpu_session.sh OUT_DIR STAGE:SECONDS [STAGE:SECONDS ...]
# STAGE `tests` runs the rasterizer, BVH, FEM, frame-loop and renderer tests on the GPU (SIMBENCH_TEST_DEVICE=cuda), where
# threads and streams really run at once (GPU_TESTS_K=EXPR: only those pytest -k selects). The stages' output goes to OUT_DIR/stages.log; their JSON results land in OUT_DIR
# and the table folders are packed into OUT_DIR/tables.tgz, since a device call brings back few files.
# A kernel cache carried as .dev/kc (benchmarks/kernel_cache.py build .dev/kc) is used from a writable
# copy, so no stage waits for simbench's kernels to compile.
set -uo pipefail
out=$1
shift
mkdir -p "$out"
if [ -d .dev/kc ] && [ -z "${WARP_CACHE_PATH:-}" ]; then
  mkdir -p /tmp/kc && cp -rn .dev/kc/. /tmp/kc/ && export WARP_CACHE_PATH=/tmp/kc
fi
for item in "$@"; do
  stage=${item%%:*}
  seconds=${item##*:}
  start=$(date +%s)
  if [ "$stage" = tests ]; then
    SIMBENCH_TEST_DEVICE=cuda timeout "$seconds" python3 -m pytest -v --maxfail=3 -p no:cacheprovider \
      -k "${GPU_TESTS_K:-}" tests/test_raster.py tests/test_bvh.py tests/test_fem.py tests/test_simulation.py \
      tests/test_rigid_warp.py tests/test_render.py tests/test_shadows.py tests/test_stages.py >"$out/stage.log" 2>&1
  else
    timeout "$seconds" bash benchmarks/gpu_runs.sh "$stage" "$out/work" >"$out/stage.log" 2>&1
  fi
  rc=$?
  { echo "== $stage: exit $rc after $(( $(date +%s) - start )) s (limit $seconds s)"; cat "$out/stage.log"; } >>"$out/stages.log"
  echo "== $stage: exit $rc after $(( $(date +%s) - start )) s (limit $seconds s)"
  tail -n 3 "$out/stage.log"
  rm "$out/stage.log"
done
if [ -d "$out/work" ]; then
  (cd "$out/work" && find . -maxdepth 1 -name '*.json' -exec mv {} .. \;)
  tables=$(cd "$out/work" && ls -d table_* 2>/dev/null)
  [ -n "$tables" ] && tar -czf "$out/tables.tgz" -C "$out/work" $tables
  rm -rf "$out/work"
fi
