"""Scenario -> Scene: camera, lights, materials and the two triangle lists as Warp device arrays.

The *static list* (floor, sphere, walls, mirrors, static meshes) is built once. The *dynamic list*
holds every instance of the scenario's dynamic template; its topology (index buffer) is fixed at
creation and only its vertex buffer is rewritten each frame, by the physics.

Object ids are global: static objects take 0..S-1 in file order, dynamic instances S..S+N-1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from simbench.meshes import Mesh
from simbench.normals import CREASE_DEG, CornerFaces, compute_corner_normals, make_corner_faces
from simbench.scenario import MaterialConfig, PhysicsConfig, RenderConfig, Scenario
from simbench.shapes import Shape, Sphere, static_shapes, template_mesh


@dataclass(frozen=True)
class Camera:
    position: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_deg: float  # vertical

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit (right, up, forward) vectors of the view, right-handed, forward towards the target."""
        forward = self.target - self.position
        forward = forward / np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        if np.linalg.norm(right) < 1e-9:  # looking along `up`: pick any perpendicular
            right = np.cross(forward, [1.0, 0.0, 0.0] if abs(forward[0]) < 0.9 else [0.0, 1.0, 0.0])
        right = right / np.linalg.norm(right)
        return right, np.cross(right, forward), forward

    def orbited(self, degrees: float) -> Camera:
        """The camera with its eye turned by `degrees` about the vertical axis through its target."""
        if degrees == 0.0:
            return self
        a = math.radians(degrees)
        turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        return Camera(self.target + turn @ (self.position - self.target), self.target, self.up, self.fov_deg)


@dataclass(frozen=True)
class Light:
    kind: str  # "point" | "directional"
    position: np.ndarray
    direction: np.ndarray  # unit, the direction light travels
    radiance: np.ndarray  # color * intensity


@dataclass
class Materials:
    """One row per material, as device arrays indexed by a triangle's material id."""

    names: list[str]
    albedo: wp.array  # vec3
    checker_albedo: wp.array  # vec3; equal to albedo where the material has no checker
    checker_size: wp.array  # float32, metres
    reflectivity: wp.array  # float32 in [0, 1]


@dataclass
class TriangleList:
    """One vertex buffer and one index buffer, plus per-triangle material and object ids."""

    points: wp.array  # vec3, world space
    indices: wp.array  # int32, 3 per triangle
    triangle_material: wp.array  # int32
    triangle_object: wp.array  # int32, global object id
    corner_faces: CornerFaces  # which faces each corner's shading normal averages (normals.py)
    normals: wp.array  # vec3, 3 per triangle: shading normals, from update_normals()

    def update_normals(self) -> None:
        """The shading normals from the current vertices (after the vertices change)."""
        compute_corner_normals(self.corner_faces, self.indices, self.points, self.normals)

    @property
    def num_triangles(self) -> int:
        return self.indices.shape[0] // 3

    @property
    def num_vertices(self) -> int:
        return self.points.shape[0]


def triangle_list(points: np.ndarray, faces: np.ndarray, material: np.ndarray, objects: np.ndarray,
                  device: wp.Device, crease_deg: float = CREASE_DEG) -> TriangleList:
    """A TriangleList on `device` from host arrays (faces (F, 3), per-face material and object ids), its
    shading normals computed."""
    indices = np.asarray(faces).reshape(-1)
    out = TriangleList(
        points=wp.array(np.asarray(points, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
        indices=wp.array(indices.astype(np.int32), dtype=wp.int32, device=device),
        triangle_material=wp.array(np.asarray(material, np.int32), dtype=wp.int32, device=device),
        triangle_object=wp.array(np.asarray(objects, np.int32), dtype=wp.int32, device=device),
        corner_faces=make_corner_faces(np.asarray(points, float).reshape(-1, 3), indices, device, crease_deg),
        normals=wp.zeros(len(indices), dtype=wp.vec3, device=device),
    )
    out.update_normals()
    return out


@dataclass
class VertexLayout:
    """How the physics fills the dynamic list's vertex buffer: vertex v is template vertex
    `vertex_local[v]` of object `vertex_instance[v]`; object i owns vertices [i * V, (i + 1) * V)."""

    template_points: wp.array  # vec3, the template's rest vertices (scaled), body frame
    vertex_instance: wp.array  # int32
    vertex_local: wp.array  # int32

    @property
    def num_vertices(self) -> int:
        return self.vertex_instance.shape[0]


@dataclass
class PhysicsScene:
    """What the physics needs: its settings, the static shapes it collides with, the dynamic objects'
    template and spawn poses, and the layout of the vertex buffer it writes."""

    config: PhysicsConfig
    source: str  # the scenario file, named in errors
    device: wp.Device
    shapes: list[Shape]
    kind: str  # the template's kind, named in errors
    template: Mesh
    spawn_positions: np.ndarray  # (N, 3): each body's origin
    spawn_quaternions: np.ndarray  # (N, 4), w x y z (MuJoCo's order)
    layout: VertexLayout

    @property
    def count(self) -> int:
        return len(self.spawn_positions)


@dataclass
class RenderScene:
    """What the renderer needs: its settings, the camera, lights and materials, both triangle lists,
    which objects cast shadows, and the box the dynamic objects can reach (the shadow maps' extent)."""

    config: RenderConfig
    device: wp.Device
    camera: Camera
    lights: list[Light]
    materials: Materials
    static: TriangleList
    dynamic: TriangleList  # its vertex buffer is the one the physics writes each frame
    casts_shadow: np.ndarray  # per object id (static objects, then dynamic ones): 1 if it casts shadows
    dynamic_reach: tuple[np.ndarray, np.ndarray] | None  # (lo, hi) round every place a dynamic object can be
    orbit: float = 0.0  # degrees per frame the camera turns about its target (camera.orbit)

    def camera_at(self, frame: int) -> Camera:
        """The camera of frame `frame` (frame 0's is `camera`)."""
        return self.camera.orbited(self.orbit * frame)

    @property
    def num_triangles(self) -> int:
        return self.static.num_triangles + self.dynamic.num_triangles


@dataclass
class Scene:
    scenario: Scenario
    device: wp.Device
    physics: PhysicsScene
    render: RenderScene
    static_names: list[str]

    @property
    def num_triangles(self) -> int:
        return self.render.num_triangles

    def summary(self) -> dict:
        lo, hi = self.static_bounds()
        render = self.render
        return {
            "scenario": self.scenario.name,
            "count": self.physics.count,
            "kind": self.physics.kind,
            "triangles": {
                "total": self.num_triangles,
                "static": render.static.num_triangles,
                "dynamic": render.dynamic.num_triangles,
                "per_instance": self.physics.template.num_triangles,
            },
            "vertices": {"static": render.static.num_vertices, "dynamic": render.dynamic.num_vertices},
            "static_objects": self.static_names,
            "materials": render.materials.names,
            "lights": [light.kind for light in render.lights],
            "resolution": list(render.config.resolution),
            "frames": self.scenario.frames,
            "device": str(self.device),
            "static_bounds": [lo.tolist(), hi.tolist()],
        }

    def static_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.render.static.points.numpy()
        return p.min(axis=0), p.max(axis=0)


def _materials(configs: dict[str, MaterialConfig], device: wp.Device) -> Materials:
    names = list(configs)
    rows = [configs[n] for n in names]
    albedo = np.array([m.albedo for m in rows], np.float32).reshape(-1, 3)
    checker = np.array([m.checker_albedo or m.albedo for m in rows], np.float32).reshape(-1, 3)
    return Materials(
        names=names,
        albedo=wp.array(albedo, dtype=wp.vec3, device=device),
        checker_albedo=wp.array(checker, dtype=wp.vec3, device=device),
        checker_size=wp.array([m.checker_size for m in rows], dtype=wp.float32, device=device),
        reflectivity=wp.array([m.reflectivity for m in rows], dtype=wp.float32, device=device),
    )


def spawn_poses(
    count: int,
    radius: float,
    lo: np.ndarray,
    hi: np.ndarray,
    seed: int,
    keep_out: list[tuple[np.ndarray, float]] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Seeded, non-overlapping spawn of bounding spheres of `radius`.

    Centres are distinct random cells of a lattice of spacing 2.1 * radius filling the box [lo, hi]
    (an axis with one cell uses the box's middle), moved by at most 0.05 * radius, so no two spheres
    overlap; cells whose sphere would touch a `keep_out` sphere (centre, radius) are skipped. When the
    box holds fewer cells than `count`, it grows upward, a layer at a time (scaling runs drop their
    objects from a taller column). Each object gets a random turn about Z (quaternions w x y z).
    """
    rng = np.random.default_rng(seed)
    spacing = 2.1 * radius
    cells = np.floor((hi - lo) / spacing).astype(np.int64) + 1
    axes = [lo[a] + np.arange(cells[a]) * spacing if cells[a] > 1 else np.array([(lo[a] + hi[a]) / 2])
            for a in range(2)]
    z0 = lo[2] if cells[2] > 1 else (lo[2] + hi[2]) / 2
    layers = int(cells[2])
    while True:
        z = z0 + np.arange(layers) * spacing
        centres = np.stack(np.meshgrid(*axes, z, indexing="ij"), axis=-1).reshape(-1, 3)
        for centre, r in keep_out:
            centres = centres[np.linalg.norm(centres - centre, axis=1) > r + 1.1 * radius]
        if len(centres) >= count:
            break
        per_layer = len(axes[0]) * len(axes[1])
        layers += max(1, -(-(count - len(centres)) // per_layer))
    positions = centres[rng.choice(len(centres), size=count, replace=False)]
    positions = positions + rng.uniform(-0.05 * radius, 0.05 * radius, size=(count, 3))
    yaw = rng.uniform(0.0, 2 * math.pi, size=count)
    quats = np.stack([np.cos(yaw / 2), np.zeros(count), np.zeros(count), np.sin(yaw / 2)], axis=1)
    return positions, quats


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions w x y z -> (N, 3, 3) rotation matrices."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def posed_vertices(template: np.ndarray, positions: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """World vertices of every instance, (N * V, 3): R_i x + p_i (host reference for the device kernel)."""
    rot = quat_to_matrix(quats)
    return (np.einsum("nij,vj->nvi", rot, template) + positions[:, None, :]).reshape(-1, 3)


def build_scene(scenario: Scenario, device: str | wp.Device | None = None) -> Scene:
    """Lay out both triangle lists on `device` (default: Warp's preferred device)."""
    device = wp.get_device(device)
    material_id = {name: i for i, name in enumerate(scenario.materials)}

    shapes = static_shapes(scenario.static)
    static_meshes = [shape.mesh for shape in shapes]
    static_points, static_faces, static_mat, static_obj = [], [], [], []
    offset = 0
    for obj_id, (obj, mesh) in enumerate(zip(scenario.static, static_meshes)):
        static_points.append(mesh.vertices)
        static_faces.append(mesh.faces + offset)
        static_mat.append(np.full(mesh.num_triangles, material_id[obj.material], np.int32))
        static_obj.append(np.full(mesh.num_triangles, obj_id, np.int32))
        offset += len(mesh.vertices)
    crease = CREASE_DEG if scenario.render.smooth_normals else 0.0
    static = triangle_list(np.concatenate(static_points), np.concatenate(static_faces), np.concatenate(static_mat),
                           np.concatenate(static_obj), device, crease)

    dyn = scenario.dynamic
    template = template_mesh(dyn.kind, dyn.scale, dyn.segments)
    nv, nt = len(template.vertices), template.num_triangles
    radius = float(np.linalg.norm(template.vertices - template.vertices.mean(axis=0), axis=1).max())
    keep_out = [(shape.centre, shape.radius) for shape in shapes if isinstance(shape, Sphere)]
    positions, quats = spawn_poses(
        dyn.count, radius, np.asarray(dyn.spawn_min), np.asarray(dyn.spawn_max), dyn.seed, keep_out
    )
    # Spawn positions are the template's bounding-sphere centre; bodies are posed at their origin.
    positions = positions - np.einsum("nij,j->ni", quat_to_matrix(quats), template.vertices.mean(axis=0))
    first_object = len(scenario.static)
    n = dyn.count
    faces = (template.faces[None] + (np.arange(n) * nv)[:, None, None]).reshape(-1)
    dynamic = TriangleList(
        points=wp.array(posed_vertices(template.vertices, positions, quats).astype(np.float32),
                        dtype=wp.vec3, device=device),
        indices=wp.array(faces.astype(np.int32), dtype=wp.int32, device=device),
        triangle_material=wp.full(n * nt, material_id[dyn.material], dtype=wp.int32, device=device),
        triangle_object=wp.array(np.repeat(np.arange(n, dtype=np.int32) + first_object, nt),
                                 dtype=wp.int32, device=device),
        corner_faces=make_corner_faces(template.vertices, template.faces.reshape(-1), device, crease),
        normals=wp.zeros(len(faces), dtype=wp.vec3, device=device),
    )
    dynamic.update_normals()  # the physics backends write vertices; Simulation then updates these
    layout = VertexLayout(
        template_points=wp.array(template.vertices.astype(np.float32), dtype=wp.vec3, device=device),
        vertex_instance=wp.array(np.repeat(np.arange(n, dtype=np.int32), nv), dtype=wp.int32, device=device),
        vertex_local=wp.array(np.tile(np.arange(nv, dtype=np.int32), n), dtype=wp.int32, device=device),
    )
    physics = PhysicsScene(scenario.physics, scenario.source, device, shapes, dyn.kind, template, positions, quats,
                           layout)

    cam = scenario.camera
    camera = Camera(np.asarray(cam.position, float), np.asarray(cam.target, float), np.asarray(cam.up, float),
                    cam.fov)
    lights = []
    for lc in scenario.lights:
        direction = np.asarray(lc.direction, float)
        lights.append(Light(lc.kind, np.asarray(lc.position, float),
                            direction / max(np.linalg.norm(direction), 1e-12),
                            np.asarray(lc.color, float) * lc.intensity))
    casts_shadow = np.array([shape.casts_shadow for shape in shapes] + [True] * n, np.int32)
    render = RenderScene(scenario.render, device, camera, lights, _materials(scenario.materials, device), static,
                         dynamic, casts_shadow, _dynamic_reach(scenario, template, static.points.numpy()), cam.orbit)
    names = [f"{obj.kind}:{obj.material}" for obj in scenario.static]
    return Scene(scenario, device, physics, render, names)


def _dynamic_reach(scenario: Scenario, template: Mesh, static_points: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """The spawn box grown by an object's size, down to the lowest static point: where the dynamic
    objects can be (None without any)."""
    if not scenario.dynamic.count:
        return None
    size = float(np.linalg.norm(template.vertices.max(0) - template.vertices.min(0)))
    lo = np.array(scenario.dynamic.spawn_min) - size
    hi = np.array(scenario.dynamic.spawn_max) + size
    lo[2] = min(lo[2], static_points[:, 2].min() if len(static_points) else 0.0)
    return lo, hi
