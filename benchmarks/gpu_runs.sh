#!/usr/bin/env bash
# The GPU measurements behind benchmarks/results, one stage per call (each fits a 10-minute slot):
#   bash benchmarks/gpu_runs.sh STAGE OUT_DIR
#   (several stages in one call, each under a time limit: benchmarks/gpu_session.sh)
#   STAGE: physics | fem | physics2000 | render | render_goals | frame_phases | shadows | table1 | table2 | large | large_mujoco | large_mujoco_warp | bench |
#          bvh | pile | tuning | ab
# The tables of bunnies run once per rigid backend (MuJoCo C, MJWarp), into OUT_DIR/table_*_BACKEND.
# A table stage resumes from OUT_DIR/table_* if an earlier, interrupted call left rows there.
set -euo pipefail
stage=$1
out=$2
mkdir -p "$out"
res=1920x1080
case "$stage" in
  physics)  # rigid backends and their settings at 30 and 300 bunnies (fewer, longer substeps included)
    python3 benchmarks/physics_backends.py --device cuda --rigid-counts 30,300 --fem-counts "" \
      --rigid-cases mujoco-1thread,mujoco-pool,mujoco-pool-sub4,mujoco-pool-sub2,mujoco_warp-it20,mujoco_warp-it20-sub4,mujoco_warp-it20-sub2 \
      --out "$out/physics_backends.json" ;;
  fem)  # the FEM alone: the shipped solver, fewer passes, a block per object; 5 and 30 teapots, 120 frames
    python3 benchmarks/physics_backends.py --device cuda --rigid-counts "" --fem-counts 5,30 --fem-frames 120 \
      --fem-cases jacobi-6,jacobi-4,jacobi-6-block128,jacobi-6-block256,jacobi-4-block256,jacobi-6-block512 \
      --out "$out/physics_fem.json" ;;
  physics2000)  # the pile: MuJoCo C on its pool (a few frames) and MJWarp's settings, 100 frames each
    python3 benchmarks/physics_backends.py --device cuda --rigid-counts 2000 --rigid-frames 100 --fem-counts "" \
      --rigid-cases mujoco-pool,mujoco_warp,mujoco_warp-it100,mujoco_warp-it20-hull32,mujoco_warp-it5-hull32 \
      --out "$out/physics_backends_2000.json" ;;
  render)  # per-pass, whole-frame (graph) and per-kernel times; then over kept static layers and answers
    python3 benchmarks/render.py --device cuda --frames 100 --kernels --compare-resolve-sky --cases "" \
      --timing-cases bunnies:5,bunnies:30,teapots:5,teapots:30,bunnies:2000 --out "$out/render.json"
    python3 benchmarks/render.py --device cuda --frames 100 --kernels --cases "" --set render.reuse_static=true \
      --timing-cases bunnies:5,bunnies:30,teapots:5,teapots:30,mirrors:4 --out "$out/render_reuse_static.json" ;;
  render_goals)  # the render goals' cases alone (1080p, 5 and 30 objects), full and over kept layers: a short slot
    cases=bunnies:5,bunnies:30,teapots:5,teapots:30
    python3 benchmarks/render.py --device cuda --frames 100 --kernels --cases "" --timing-cases $cases \
      --out "$out/render.json"
    python3 benchmarks/render.py --device cuda --frames 100 --kernels --cases "" --set render.reuse_static=true \
      --timing-cases $cases --out "$out/render_reuse_static.json" ;;
  frame_phases)  # where a frame's wall time goes on the host, overlapped and in turn (MuJoCo C, the FEM)
    python3 benchmarks/frame_phases.py --device cuda --out "$out/frame_phases.json" ;;
  shadows)  # the frame with shadow maps and with hybrid shadows, and (maps) with flat shading
    cases=bunnies:5,bunnies:30,teapots:5,teapots:30,mirrors:4
    python3 benchmarks/render.py --device cuda --frames 50 --cases "" --timing-cases $cases --shadows map,hybrid \
      --out "$out/render_shadows.json"
    python3 benchmarks/render.py --device cuda --frames 50 --cases "" --timing-cases $cases --shadows map \
      --set render.smooth_normals=false --out "$out/render_flat.json" ;;
  table1)  # the paper's Table I (rigid bunnies), with each rigid backend; then ours without overlap
    for b in mujoco mujoco_warp; do
      python3 -m simbench table bunnies --device cuda --resolution $res --frames 300 --reference-every 150 \
        --set physics.rigid.backend=$b --resume --out "$out/table_bunnies_$b"
    done
    for b in mujoco mujoco_warp; do
      python3 -m simbench table bunnies --device cuda --resolution $res --frames 300 --reference-every 150 \
        --implementations simbench --set physics.rigid.backend=$b --set physics.overlap=false --resume \
        --out "$out/table_bunnies_${b}_sequential"
    done ;;
  table2)  # the paper's Table II (deformable teapots, our FEM); then ours without overlap
    python3 -m simbench table teapots --device cuda --resolution $res --frames 300 --reference-every 150 \
      --resume --out "$out/table_teapots"
    python3 -m simbench table teapots --device cuda --resolution $res --frames 300 --reference-every 150 \
      --implementations simbench --set physics.overlap=false --resume --out "$out/table_teapots_sequential" ;;
  large|large_mujoco|large_mujoco_warp)  # past the paper, the largest first; `large` runs both backends
    backends=${stage#large_}; [ "$stage" = large ] && backends="mujoco_warp mujoco"
    for b in $backends; do
      python3 -m simbench table bunnies --counts 2000,1000,300,100 --device cuda --resolution $res --frames 100 \
        --reference-every 100 --set physics.rigid.backend=$b --resume --out "$out/table_bunnies_large_$b"
    done ;;
  bench)  # the gpu regression suite's baseline
    python3 -m simbench bench --suite gpu --baseline "$out/baseline_gpu.json" --update-baseline ;;
  bvh)  # our LBVH's builders (Karras, PLOC, H-PLOC) against wp.Mesh's
    python3 benchmarks/bvh.py --device cuda --out "$out/bvh.json" ;;
  pile)  # 300 frames of a 2,000-bunny pile (MJWarp): refit, rebuild every frame, and rebuilt when the cost grows
    python3 -m simbench table bunnies --counts 2000 --device cuda --resolution $res --frames 300 --reference-every 300 \
      --implementations simbench,rebuild --set physics.rigid.backend=mujoco_warp --resume --out "$out/table_pile"
    python3 -m simbench table bunnies --counts 2000 --device cuda --resolution $res --frames 300 --reference-every 300 \
      --implementations simbench --set physics.rigid.backend=mujoco_warp --set render.bvh.rebuild_when_cost_grows=1.5 \
      --resume --out "$out/table_pile_rebuild_1.5" ;;
  ab)  # this tree, each tree of .dev/ab (benchmarks/ab_trees.py), this tree again: the render goals' cases
    # (or AB_CASES), per pass, as a graph and per kernel, one after another on this machine; AB_SET=KEY=VALUE:
    # a scenario key for every run (render.reuse_static=true)
    cases=${AB_CASES:-bunnies:5,bunnies:30,teapots:5,teapots:30}
    out=$(cd "$out" && pwd)
    root=$(pwd)
    k=0
    for tree in . .dev/ab/*/ .; do
      [ -f "$tree/COMMIT" ] || [ "$tree" = . ] || continue
      k=$((k + 1))
      name=$([ "$tree" = . ] && echo this || basename "$tree")
      (cd "$tree" && if [ "$tree" != . ]; then
         export SIMBENCH_COMMIT=$(cat COMMIT) WARP_CACHE_PATH=/tmp/kc_$name
         mkdir -p "$WARP_CACHE_PATH" && cp -r kc/. "$WARP_CACHE_PATH"/
         # a module this tree shares with the working tree is named by the same hash: its build is the same
         [ -d "$root/.dev/kc" ] && cp -rn "$root/.dev/kc/." "$WARP_CACHE_PATH"/
       fi
       python3 benchmarks/render.py --device cuda --frames 60 --kernels --cases "" --timing-cases $cases \
         ${AB_SET:+--set "$AB_SET"} --out "$out/render_ab_${k}_$name${AB_SET:+_set}.json")
    done ;;
  tuning)  # register caps and block sizes of the heaviest kernels
    python3 benchmarks/kernel_tuning.py --device cuda --out "$out/kernel_tuning.json" ;;
  *) echo "gpu_runs.sh: unknown stage '$stage' (expected one of the STAGEs above)" >&2
     exit 2 ;;
esac
