#!/usr/bin/env bash
# The GPU measurements behind benchmarks/results, one stage per call (each fits a 10-minute slot):
#   bash benchmarks/gpu_runs.sh STAGE OUT_DIR      STAGE: render | table1 | table2 | large | bench | bvh | tuning
# A table stage resumes from OUT_DIR/table_* if an earlier, interrupted call left rows there.
set -euo pipefail
stage=$1
out=$2
mkdir -p "$out"
res=1920x1080
case "$stage" in
  render)  # per-pass, whole-frame (graph) and per-kernel times
    python3 benchmarks/render.py --device cuda --frames 100 --kernels --compare-resolve-sky --cases "" \
      --timing-cases bunnies:5,bunnies:30,teapots:5,teapots:30,bunnies:2000 --out "$out/render.json" ;;
  table1|table2)  # the paper's Table I (rigid bunnies) or Table II (deformable teapots)
    s=$([ "$stage" = table1 ] && echo bunnies || echo teapots)
    python3 -m simbench table "$s" --device cuda --resolution $res --frames 300 --reference-every 150 \
      --resume --out "$out/table_$s" ;;
  large)  # past the paper: up to a million dynamic triangles, the largest first
    python3 -m simbench table bunnies --counts 2000,1000,300,100 --device cuda --resolution $res --frames 100 \
      --reference-every 100 --resume --out "$out/table_bunnies_large" ;;
  bench)  # the gpu regression suite's baseline
    python3 -m simbench bench --suite gpu --baseline "$out/baseline_gpu.json" --update-baseline ;;
  bvh)  # our LBVH (Karras, PLOC) against wp.Mesh
    python3 benchmarks/bvh.py --device cuda --out "$out/bvh.json" ;;
  tuning)  # register caps and block sizes of the heaviest kernels
    python3 benchmarks/kernel_tuning.py --device cuda --out "$out/kernel_tuning.json" ;;
  *) echo "gpu_runs.sh: unknown stage '$stage' (expected render, table1, table2, large, bench, bvh or tuning)" >&2; exit 2 ;;
esac
