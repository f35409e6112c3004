"""Benchmark: our LBVH against Warp's own BVH (wp.Mesh) — build, refit and closest-hit throughput.

Scenes are fields of 500-triangle bunnies (30 / 300 / 3000 of them: 15K / 150K / 1.5M triangles).
Rays: coherent camera rays (one per pixel) and incoherent random rays inside the scene's box.
Both structures run in the same process on the same device, on the same rays; their hit distances
are compared as a sanity check.

    python3 benchmarks/bvh.py --device cuda --out benchmarks/results/bvh_h100.json
    python3 benchmarks/bvh.py --device cpu --sizes 30,300 --resolution 320x180 --random-rays 50000
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from measure import device_samples, graph_samples, wall_samples

from simbench import meshes
from simbench.cli import OneLineParser, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.provenance import provenance
from simbench.render.bvh.lbvh import IN_FRAME_BUILDERS, LBVH
from simbench.render.bvh.query import closest_hits
from simbench.render.frame.types import Hit

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


def bunny_field(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """`count` bunnies on a square lattice, 0.35 m apart, each turned at random about Z."""
    bunny = meshes.load_bunny()
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(count))
    ij = np.stack(np.unravel_index(np.arange(count), (side, side)), axis=1)
    offsets = np.concatenate([(ij - side / 2) * 0.35, np.zeros((count, 1))], axis=1)
    yaw = rng.uniform(0, 2 * np.pi, count)
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((count, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1
    v = np.einsum("nij,vj->nvi", rot, bunny.vertices) + offsets[:, None]
    f = bunny.faces[None] + (np.arange(count) * len(bunny.vertices))[:, None, None]
    return v.reshape(-1, 3).astype(np.float32), f.reshape(-1).astype(np.int32)


def camera_rays(points: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = points.min(0), points.max(0)
    centre = (lo + hi) / 2
    extent = float(np.linalg.norm(hi - lo))
    eye = centre + np.array([0.0, -0.75, 0.55]) * extent
    forward = centre - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan = math.tan(math.radians(45.0) / 2)
    x = (np.arange(width) + 0.5) / width * 2 - 1
    y = 1 - (np.arange(height) + 0.5) / height * 2
    xx, yy = np.meshgrid(x * tan * width / height, y * tan)
    d = forward + xx[..., None] * right + yy[..., None] * up
    d = d.reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(eye, d.shape).astype(np.float32), d.astype(np.float32)


def random_rays(points: np.ndarray, count: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo, hi = points.min(0), points.max(0)
    o = rng.uniform(lo, hi, (count, 3))
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o.astype(np.float32), d.astype(np.float32)


@wp.kernel
def _trace_wp_mesh_kernel(
    mesh: wp.uint64,
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    t_out: wp.array(dtype=wp.float32),
    tri_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    q = wp.mesh_query_ray(mesh, origins[i], directions[i], 1.0e30)
    t_out[i] = wp.where(q.result, q.t, 1.0e30)
    tri_out[i] = wp.where(q.result, q.face, -1)


def _median(samples: list[float] | None) -> float | None:
    return None if samples is None else statistics.median(samples)


def lbvh_tracer(bvh: LBVH):
    """For `_trace_rates`: our tree's closest hits, by the host-query module's own launch."""

    def prepare(o: wp.array, d: wp.array):
        hits = wp.empty(o.shape[0], dtype=Hit, device=o.device)
        max_t = wp.full(o.shape[0], 1.0e30, dtype=wp.float32, device=o.device)
        return (lambda: closest_hits(bvh.view, o, d, max_t, hits)), (lambda: hits.numpy()["t"])

    return prepare


def wp_mesh_tracer(mesh: wp.Mesh):
    def prepare(o: wp.array, d: wp.array):
        t_out = wp.empty(o.shape[0], dtype=wp.float32, device=o.device)
        tri_out = wp.empty(o.shape[0], dtype=wp.int32, device=o.device)
        return (lambda: wp.launch(_trace_wp_mesh_kernel, o.shape[0], inputs=[mesh.id, o, d], outputs=[t_out, tri_out],
                                  device=o.device)), t_out.numpy

    return prepare


def _trace_rates(prepare, rays: dict, device, repeats: int) -> tuple[dict, dict]:
    """Closest-hit throughput over each ray set (Mrays/s), and the hit distances."""
    rates, hits = {}, {}
    for name, (o, d) in rays.items():
        trace, distances = prepare(o, d)
        rates[f"{name}_mrays_per_s"] = o.shape[0] / _median(device_samples(trace, device, repeats)) / 1e3
        hits[name] = distances()
    return rates, hits


def _agreement(hits: dict, reference: dict) -> dict:
    """Fraction of rays whose hit distance matches the reference's (misses count as 1e30)."""
    return {f"{name}_t_agreement": float(np.isclose(np.minimum(t, 1e30), np.minimum(reference[name], 1e30),
                                                    rtol=1e-4).mean()) for name, t in hits.items()}


OUR_BUILDERS = {"ours": "karras", "ours_ploc": "ploc", "ours_hploc": "hploc"}  # result key: builder


def bench_size(count: int, device, resolution: tuple[int, int], n_random: int, repeats: int) -> dict:
    v, f = bunny_field(count)
    points = wp.array(v, dtype=wp.vec3, device=device)
    indices = wp.array(f, dtype=wp.int32, device=device)
    ray_sets = {
        "coherent": camera_rays(v, *resolution),
        "incoherent": random_rays(v, n_random),
    }
    rays = {k: (wp.array(o, dtype=wp.vec3, device=device), wp.array(d, dtype=wp.vec3, device=device))
            for k, (o, d) in ray_sets.items()}
    out = {"bunnies": count, "triangles": len(f) // 3}

    karras_hits = None
    for key, builder in OUR_BUILDERS.items():
        ours = LBVH(points, indices, builder=builder)
        res = {"build_ms": _median(wall_samples(ours.rebuild, device, repeats)),
               # in the frame: launches only, replayed as a graph (PLOC's trees rebuild by H-PLOC there)
               "build_graph_ms": (_median(graph_samples(ours.rebuild_in_frame, device, repeats))
                                  if builder in IN_FRAME_BUILDERS else None),
               "refit_ms": _median(device_samples(ours.refit, device, repeats)),
               "refit_graph_ms": _median(graph_samples(ours.refit, device, repeats)),
               "sah_cost": ours.sah_cost(), "depth": ours.depth()}
        rates, hits = _trace_rates(lbvh_tracer(ours), rays, device, repeats)
        res.update(rates)
        if karras_hits is None:
            karras_hits = hits
        else:  # the same hits as the Karras tree's
            res.update(_agreement(hits, karras_hits))
        out[key] = res

    # Warp builds lbvh and cuBQL trees on CUDA devices only (on the CPU it would build SAH under their name)
    for constructor in ("lbvh", "sah", "cubql") if device.is_cuda else ("sah",):
        def construct(constructor=constructor):
            return wp.Mesh(points=points, indices=indices, bvh_constructor=constructor)

        mesh = construct()
        res = {"build_ms": _median(wall_samples(construct, device, repeats)),
               "refit_ms": _median(device_samples(mesh.refit, device, repeats)),
               "refit_graph_ms": _median(graph_samples(mesh.refit, device, repeats))}
        rates, hits = _trace_rates(wp_mesh_tracer(mesh), rays, device, repeats)
        res.update(rates)
        res.update(_agreement(hits, karras_hits))
        out[f"wp_mesh_{constructor}"] = res
    return out


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None)
    p.add_argument("--sizes", default="30,300,3000", help="bunny counts (500 triangles each)")
    p.add_argument("--resolution", default="1920x1080")
    p.add_argument("--random-rays", type=int, default=2_000_000)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--out", type=Path, default=None, help="JSON file to write (atomically)")
    args = p.parse_args()
    device = init_device(args.device)
    width, height = (int(x) for x in args.resolution.split("x"))
    result = {
        "benchmark": "bvh",
        **provenance(),
        "device": device.name if device.is_cuda else "cpu",
        "device_alias": device.alias,
        "resolution": [width, height],
        "random_rays": args.random_rays,
        "timing": "build: synchronised wall time, median; build_graph, refit and rays: CUDA events (CPU: wall), "
                  "median",
        "sizes": [],
    }
    for count in (int(c) for c in args.sizes.split(",")):
        row = bench_size(count, device, (width, height), args.random_rays, args.repeats)
        result["sizes"].append(row)
        print(f"{row['triangles']:>9,} tris:", flush=True)
        for key in (*OUR_BUILDERS, *(k for k in row if k.startswith("wp_mesh_"))):
            r = row[key]
            print(f"  {key:14s} build {r['build_ms']:8.3f} ms, refit {r['refit_ms']:7.3f} ms, "
                  f"coherent {r['coherent_mrays_per_s']:6.0f}, incoherent {r['incoherent_mrays_per_s']:6.0f} Mrays/s"
                  + (f", SAH {r['sah_cost']:.1f}" if "sah_cost" in r else ""), flush=True)
        if args.out:
            write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "bvh.py"))
