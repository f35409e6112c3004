#!/usr/bin/env bash
# The GPU measurements behind benchmarks/results, one stage per call (each fits a 10-minute slot):
#   bash benchmarks/gpu_runs.sh STAGE OUT_DIR
#   STAGE: physics | render | table1 | table2 | large | bench | bvh | tuning
# The tables of bunnies run once per rigid backend (MuJoCo C, MJWarp), into OUT_DIR/table_*_BACKEND.
# A table stage resumes from OUT_DIR/table_* if an earlier, interrupted call left rows there.
set -euo pipefail
stage=$1
out=$2
mkdir -p "$out"
res=1920x1080
case "$stage" in
  physics)  # rigid backends and their settings (30, 300, 2,000 bunnies); FEM solvers (30 teapots)
    python3 benchmarks/physics_backends.py --device cuda --out "$out/physics_backends.json" ;;
  render)  # per-pass, whole-frame (graph) and per-kernel times
    python3 benchmarks/render.py --device cuda --frames 100 --kernels --compare-resolve-sky --cases "" \
      --timing-cases bunnies:5,bunnies:30,teapots:5,teapots:30,bunnies:2000 --out "$out/render.json" ;;
  table1)  # the paper's Table I (rigid bunnies), with each rigid backend
    for b in mujoco mujoco_warp; do
      python3 -m simbench table bunnies --device cuda --resolution $res --frames 300 --reference-every 150 \
        --set physics.rigid.backend=$b --resume --out "$out/table_bunnies_$b"
    done ;;
  table2)  # the paper's Table II (deformable teapots, our FEM)
    python3 -m simbench table teapots --device cuda --resolution $res --frames 300 --reference-every 150 \
      --resume --out "$out/table_teapots" ;;
  large)  # past the paper: up to a million dynamic triangles, the largest first, with each rigid backend
    for b in mujoco_warp mujoco; do
      python3 -m simbench table bunnies --counts 2000,1000,300,100 --device cuda --resolution $res --frames 100 \
        --reference-every 100 --set physics.rigid.backend=$b --resume --out "$out/table_bunnies_large_$b"
    done ;;
  bench)  # the gpu regression suite's baseline
    python3 -m simbench bench --suite gpu --baseline "$out/baseline_gpu.json" --update-baseline ;;
  bvh)  # our LBVH (Karras, PLOC) against wp.Mesh
    python3 benchmarks/bvh.py --device cuda --out "$out/bvh.json" ;;
  tuning)  # register caps and block sizes of the heaviest kernels
    python3 benchmarks/kernel_tuning.py --device cuda --out "$out/kernel_tuning.json" ;;
  *) echo "gpu_runs.sh: unknown stage '$stage' (expected physics, render, table1, table2, large, bench, bvh or tuning)" >&2
     exit 2 ;;
esac
