"""The FEM's contacts, one launch a substep: the embedded surface against the static list (floors,
spheres, walls, static meshes), and lattice nodes against other objects' nodes through a wp.HashGrid.
Each contact adds a correction and a count per node; the substep's end averages them."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from simbench.physics.fem_surface import Embedding, embedded, embedding_of
from simbench.physics.fem_types import FemScratch, FemState, TetModel
from simbench.scene import PhysicsScene
from simbench.shapes import MeshShape, Panels, Plane, Sphere

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.struct
class Obstacles:
    """The static list as the FEM's contacts see it: a floor height, spheres, and wall panels (walls,
    and each facet of a curved wall) as rectangles: bottom centre, in-plane right and front normal."""

    floor_height: float
    sphere_centre: wp.array(dtype=wp.vec3)
    sphere_radius: wp.array(dtype=wp.float32)
    panel_origin: wp.array(dtype=wp.vec3)
    panel_right: wp.array(dtype=wp.vec3)
    panel_normal: wp.array(dtype=wp.vec3)
    panel_size: wp.array(dtype=wp.vec2)  # half width, height
    meshes: wp.array(dtype=wp.uint64)  # wp.Mesh ids of static bunnies and teapots (thin shells)


WALL_SLAB = 0.03  # metres behind a panel's front face that still count as inside it
MESH_MARGIN = 0.005  # metres a surface vertex keeps from a static mesh, on the side it came from


@wp.func
def _mesh_correction(mesh: wp.uint64, p: wp.vec3, p_prev: wp.vec3) -> wp.vec3:
    """A static mesh as a thin shell: a point closer than MESH_MARGIN to it, or past it, goes back to
    MESH_MARGIN on the side of the nearest face where it was at the start of the substep."""
    reach = MESH_MARGIN + wp.length(p - p_prev)
    q = wp.mesh_query_point_no_sign(mesh, p, reach)
    if not q.result:
        return wp.vec3(0.0)
    c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
    n = wp.mesh_eval_face_normal(mesh, q.face)
    side = wp.where(wp.dot(p_prev - c, n) >= 0.0, 1.0, -1.0)
    gap = side * wp.dot(p - c, n)
    if gap >= MESH_MARGIN:
        return wp.vec3(0.0)
    return n * (side * (MESH_MARGIN - gap))


@wp.func
def _obstacle_correction(obstacles: Obstacles, p: wp.vec3, p_prev: wp.vec3) -> wp.vec3:
    correction = wp.vec3(0.0)
    for m in range(obstacles.meshes.shape[0]):
        correction += _mesh_correction(obstacles.meshes[m], p, p_prev)
    for s in range(obstacles.sphere_centre.shape[0]):
        d = p - obstacles.sphere_centre[s]
        dist = wp.length(d)
        gap = obstacles.sphere_radius[s] - dist
        if gap > 0.0 and dist > 1.0e-9:
            correction += d * (gap / dist)
    for k in range(obstacles.panel_origin.shape[0]):
        r = p - obstacles.panel_origin[k]
        size = obstacles.panel_size[k]
        depth = -wp.dot(r, obstacles.panel_normal[k])
        inside = wp.abs(wp.dot(r, obstacles.panel_right[k])) <= size[0] and r[2] >= 0.0 and r[2] <= size[1]
        if inside and depth > 0.0 and depth < WALL_SLAB:
            correction += obstacles.panel_normal[k] * depth
    return correction


@wp.func
def _surface_contact(vertex: int, embedding: Embedding, obstacles: Obstacles, friction: float, state: FemState,
                     scratch: FemScratch):
    """A surface vertex against floors, spheres, walls and static meshes; its correction goes to its
    tet's nodes weighted so that the embedded point itself moves by it (w_k / sum w^2)."""
    tet, w = embedding_of(embedding, vertex)
    p = embedded(tet, w, state.x)
    q = embedded(tet, w, scratch.x_prev)
    correction = wp.vec3(0.0)
    depth = obstacles.floor_height - p[2]
    if depth > 0.0:
        correction += wp.vec3(0.0, 0.0, depth)
        slide = wp.vec3(p[0] - q[0], p[1] - q[1], 0.0)
        slip = wp.length(slide)
        if slip > 0.0:  # Coulomb: friction removes up to friction x depth of the slide
            correction -= slide * (wp.min(friction * depth, slip) / slip)
    correction += _obstacle_correction(obstacles, p, q)
    if wp.length_sq(correction) > 0.0:
        scale = 1.0 / wp.dot(w, w)
        for k in range(4):
            wp.atomic_add(scratch.delta, tet[k], correction * (w[k] * scale))
            wp.atomic_add(scratch.count, tet[k], 1)


@wp.func
def _near_another_object(p: wp.vec3, mine: int, reach: float, box_set: int, bounds_lower: wp.array2d(dtype=wp.vec3),
                         bounds_upper: wp.array2d(dtype=wp.vec3)) -> bool:
    grow = wp.vec3(reach)
    for k in range(bounds_lower.shape[1]):
        if k != mine:
            lo = bounds_lower[box_set, k] - grow
            hi = bounds_upper[box_set, k] + grow
            inside = p[0] >= lo[0] and p[1] >= lo[1] and p[2] >= lo[2]
            if inside and p[0] <= hi[0] and p[1] <= hi[1] and p[2] <= hi[2]:
                return True
    return False


# How far past another object's box of predicted positions a node still queries the grid, in contact
# radii: one radius of contact, one for the solver's moves since the prediction.
BOUNDS_REACH = 2.0


@wp.func
def _object_contact(i: int, grid: wp.uint64, node_object: wp.array(dtype=wp.int32), contact_radius: float,
                    box_set: int, state: FemState, scratch: FemScratch):
    """Lattice node i against nodes of other objects closer than contact_radius: they push each other
    apart. A node outside every other object's box skips the grid query, which is what contacts cost."""
    x = state.x
    p = x[i]
    mine = node_object[i]
    if not _near_another_object(p, mine, BOUNDS_REACH * contact_radius, box_set, scratch.bounds_lower,
                                scratch.bounds_upper):
        return
    correction = wp.vec3(0.0)
    query = wp.hash_grid_query(grid, p, contact_radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if node_object[j] != mine:
            d = p - x[j]
            dist = wp.length(d)
            if dist < contact_radius and dist > 1.0e-9:
                correction += d * (0.5 * (contact_radius - dist) / dist)
    if wp.length_sq(correction) > 0.0:
        wp.atomic_add(scratch.delta, i, correction)
        wp.atomic_add(scratch.count, i, 1)


@wp.kernel
def _contacts_kernel(
    # Model:
    model: TetModel,
    embedding: Embedding,
    obstacles: Obstacles,
    # In:
    grid: wp.uint64,
    friction: float,
    contact_radius: float,
    box_set: int,
    # Data in:
    state: FemState,
    # Data out:
    scratch: FemScratch,  # delta and count
):
    """Every contact of a substep in one launch: threads [0, surface vertices) take the surface
    against the static list, the rest a lattice node each against other objects."""
    t = wp.tid()
    vertices = embedding.vertex_local.shape[0]
    if t < vertices:
        _surface_contact(t, embedding, obstacles, friction, state, scratch)
    else:
        _object_contact(t - vertices, grid, model.node_object, contact_radius, box_set, state, scratch)


def obstacles_of(scene: PhysicsScene) -> tuple[Obstacles, list[wp.Mesh]]:
    """Floors, spheres and wall panels of the scene's shapes, and a wp.Mesh per static mesh (for its
    closest-point queries; the caller keeps the meshes alive)."""
    dev = scene.device
    floors = [s.centre[2] for s in scene.shapes if isinstance(s, Plane)]
    spheres = [s for s in scene.shapes if isinstance(s, Sphere)]
    panels = [s for s in scene.shapes if isinstance(s, Panels)]
    out = Obstacles()
    out.floor_height = min(floors) if floors else -1.0e30
    out.sphere_centre = wp.array(np.array([s.centre for s in spheres], np.float32).reshape(-1, 3), dtype=wp.vec3,
                                 device=dev)
    out.sphere_radius = wp.array([s.radius for s in spheres], dtype=wp.float32, device=dev)

    def column(values: list[np.ndarray], dtype, width: int) -> wp.array:
        stacked = np.concatenate(values) if values else np.zeros((0, width))
        return wp.array(stacked.astype(np.float32).reshape(-1, width), dtype=dtype, device=dev)

    out.panel_origin = column([p.origin for p in panels], wp.vec3, 3)
    out.panel_right = column([p.right for p in panels], wp.vec3, 3)
    out.panel_normal = column([p.normal for p in panels], wp.vec3, 3)
    out.panel_size = column([np.stack([p.half_width, np.full(len(p.half_width), p.height)], axis=1) for p in panels],
                            wp.vec2, 2)
    meshes = [wp.Mesh(points=wp.array(s.mesh.vertices.astype(np.float32), dtype=wp.vec3, device=dev),
                      indices=wp.array(s.mesh.faces.reshape(-1).astype(np.int32), dtype=wp.int32, device=dev))
              for s in scene.shapes if isinstance(s, MeshShape)]
    out.meshes = wp.array(np.array([m.id for m in meshes], np.uint64), dtype=wp.uint64, device=dev)
    return out, meshes


@dataclass(frozen=True)
class Contacts:
    """What a substep's contacts need besides the state: the lattice, the surface in it, the static
    list, the grid of nodes, and the contact rules (friction, radius)."""

    model: TetModel
    embedding: Embedding
    obstacles: Obstacles
    grid: wp.HashGrid
    friction: float
    radius: float


def contact_corrections(contacts: Contacts, box_set: int, state: FemState, scratch: FemScratch) -> None:
    """Every contact of a substep: each correction added to its nodes' `scratch.delta`, and counted in
    `scratch.count`."""
    c = contacts
    wp.launch(_contacts_kernel, c.embedding.vertex_local.shape[0] + state.x.shape[0],
              inputs=[c.model, c.embedding, c.obstacles, c.grid.id, c.friction, c.radius, box_set, state],
              outputs=[scratch], device=state.x.device)
