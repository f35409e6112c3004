"""The render surface embedded in the FEM's lattice: each vertex is 4 weights of a tetrahedron's nodes."""
from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.struct
class Embedding:
    """Where each render vertex lives: a tetrahedron of its object's lattice and 4 weights."""

    tets: wp.array(dtype=wp.vec4i)
    surface_tet: wp.array(dtype=wp.int32)  # per template vertex
    surface_weights: wp.array(dtype=wp.vec4)
    vertex_instance: wp.array(dtype=wp.int32)  # per render vertex (the dynamic list's)
    vertex_local: wp.array(dtype=wp.int32)
    tets_per_object: int


@wp.func
def embedding_of(embedding: Embedding, v: int):
    local = embedding.vertex_local[v]
    tet = embedding.tets[embedding.vertex_instance[v] * embedding.tets_per_object + embedding.surface_tet[local]]
    return tet, embedding.surface_weights[local]


@wp.func
def embedded(tet: wp.vec4i, w: wp.vec4, x: wp.array(dtype=wp.vec3)) -> wp.vec3:
    return w[0] * x[tet[0]] + w[1] * x[tet[1]] + w[2] * x[tet[2]] + w[3] * x[tet[3]]


@wp.kernel
def _embed_surface_kernel(
    # Model:
    embedding: Embedding,
    # Data in:
    x: wp.array(dtype=wp.vec3),
    # Data out:
    points: wp.array(dtype=wp.vec3),
):
    v = wp.tid()
    tet, w = embedding_of(embedding, v)
    points[v] = embedded(tet, w, x)


def embed_surface(embedding: Embedding, x: wp.array, points: wp.array) -> None:
    """Every render vertex of the deformable objects, from its tetrahedron's nodes x, into `points`."""
    wp.launch(_embed_surface_kernel, points.shape[0], inputs=[embedding, x], outputs=[points], device=x.device)
