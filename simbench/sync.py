"""Memory-ordering primitives for kernels whose threads hand data to one another: shared by the
LBVH's builders (render/bvh) and the FEM (physics), which import nothing of each other."""

from __future__ import annotations

import warp as wp


@wp.func_native("""
#if defined(__CUDA_ARCH__)
__threadfence();
#endif
""")
def threadfence(): ...  # this thread's earlier writes are visible device-wide before its later ones


@wp.func_native("""
#if defined(__CUDA_ARCH__)
__syncthreads();
#else
wp_cpu_tile_sync();
#endif
""")
def block_barrier(): ...  # the block's earlier writes are visible to all its threads (on the CPU, to its fibers
# under wp.config.enable_cpu_blocks; a block of one thread returns at once)
