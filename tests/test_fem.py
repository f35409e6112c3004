"""The Warp FEM backend (physics.dynamics = "deformable"): lattice, both solvers, contacts, graphs."""


import functools

import numpy as np
import pytest
import warp as wp
from keys import overrides
from scipy.spatial import cKDTree

from simbench.physics.deform import DeformableSolver
from simbench.physics.fem_elastic import track_rotation
from simbench.physics.fem_lattice import colour_tets
from simbench.scenario import load_scenario
from simbench.scene import build_scene, posed_vertices


def _teapot_solver(device, static=None, spawn_z=(0.3, 0.3), count=1, solver="jacobi", threads_per_object=0):
    keys = {"dynamic.spawn_min": [-0.2, -0.2, spawn_z[0]], "dynamic.spawn_max": [0.2, 0.2, spawn_z[1]],
            "physics.deformable.solver": solver, "physics.deformable.threads_per_object": threads_per_object,
            "static": static or [{"kind": "floor", "material": "floor", "size": [4.0, 4.0]}]}
    scene = build_scene(load_scenario("teapots", overrides(keys, count=count)), device)
    solver = DeformableSolver(scene.physics)
    return scene, solver, solver.make_state()


def _shape_error(template, points):
    """RMS distance after the best rigid fit (Kabsch): what deformation is left."""
    a, b = template - template.mean(0), points - points.mean(0)
    u, _, vt = np.linalg.svd(b.T @ a)
    r = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
    return float(np.sqrt(((a @ r.T - b) ** 2).sum(1).mean()))


def test_lattice_embeds_the_surface_exactly(device):
    scene, solver, state = _teapot_solver(device)
    lat = solver.model.lattice
    assert lat.surface_weights.min() >= -1e-12 and np.allclose(lat.surface_weights.sum(1), 1)
    rebuilt = np.einsum("vk,vkj->vj", lat.surface_weights, lat.nodes[lat.tets[lat.surface_tet]])
    assert np.allclose(rebuilt, scene.physics.template.vertices, atol=1e-9)
    rest = lat.nodes[lat.tets]
    volume = np.linalg.det(np.stack([rest[:, k] - rest[:, 0] for k in (1, 2, 3)], axis=2)) / 6
    assert np.allclose(np.abs(volume), (scene.scenario.physics.deformable.cell_size ** 3) / 6)
    # colours: no two tetrahedra of a colour share a node
    for colour in colour_tets(lat.tets):
        nodes = lat.tets[colour].reshape(-1)
        assert len(np.unique(nodes)) == len(nodes)
    solver.write_vertices(state, scene.render.dynamic.points)
    assert np.allclose(scene.render.dynamic.points.numpy(), posed_vertices(
        scene.physics.template.vertices, scene.physics.spawn_positions, scene.physics.spawn_quaternions), atol=1e-5)


@pytest.mark.parametrize("fem_solver", ["jacobi", "gauss_seidel"])
def test_dropped_teapot_deforms_on_impact_and_returns_to_its_rest_shape(device, fem_solver):
    scene, solver, state = _teapot_solver(device, spawn_z=(0.3, 0.3), solver=fem_solver)
    template = scene.physics.template.vertices
    height = template[:, 2].max()
    peak = 0.0
    for _ in range(70):
        solver.step(state, state)
        peak = max(peak, float(np.median(solver.strain(state))))
    solver.write_vertices(state, scene.render.dynamic.points)
    p = scene.render.dynamic.points.numpy()
    assert peak > 0.02  # it deformed on impact
    assert np.median(solver.strain(state)) < 0.3 * peak
    assert _shape_error(template, p) < 0.01 * height  # elastic: back close to its rest shape
    assert p[:, 2].min() > -0.02 * height  # and on the floor, not in it
    assert solver.check(state, 1e3) is None


@pytest.mark.parametrize("fem_solver", ["jacobi", "gauss_seidel"])
def test_teapot_resting_on_the_floor_stays_still(device, fem_solver):
    scene, solver, state = _teapot_solver(device, spawn_z=(0.0, 0.0), solver=fem_solver)
    solver.write_vertices(state, scene.render.dynamic.points)
    start = scene.render.dynamic.points.numpy().copy()
    lowest = start[:, 2].min()
    state.x.assign(state.x.numpy() - [0.0, 0.0, lowest])  # exactly touching the floor
    solver.write_vertices(state, scene.render.dynamic.points)
    start = scene.render.dynamic.points.numpy().copy()
    height = scene.physics.template.vertices[:, 2].max()
    for _ in range(40):  # it settles under its own weight...
        solver.step(state, state)
    solver.write_vertices(state, scene.render.dynamic.points)
    settled = scene.render.dynamic.points.numpy().copy()
    assert np.linalg.norm(settled - start, axis=1).max() < 0.05 * height
    for _ in range(30):  # ...then stays still: no drift, no jitter
        solver.step(state, state)
    solver.write_vertices(state, scene.render.dynamic.points)
    assert np.linalg.norm(scene.render.dynamic.points.numpy() - settled, axis=1).max() < 0.004 * height
    assert np.abs(state.v.numpy()).max() < 0.02


@pytest.mark.parametrize("wall", [
    {"kind": "wall", "material": "floor", "position": [0.0, 0.5, 0.0], "size": [3.0, 1.0]},
    {"kind": "curved_wall", "material": "floor", "position": [0.0, 0.5, 0.0], "radius": 1.0, "arc": 90.0,
     "size": [1.0, 1.0], "slices": 12},
])
def test_teapot_thrown_at_a_wall_stays_in_front_of_it(device, wall):
    static = [{"kind": "floor", "material": "floor", "size": [4.0, 4.0]}, wall]
    scene, solver, state = _teapot_solver(device, static=static, spawn_z=(0.05, 0.05))
    state.v.assign(np.tile([0.0, 6.0, 0.0], (state.x.shape[0], 1)).astype(np.float32))  # towards the wall
    deepest = -np.inf  # into the wall, whose front face is at y = 0.5, over every frame of the impact
    for _ in range(30):
        solver.step(state, state)
        solver.write_vertices(state, scene.render.dynamic.points)
        deepest = max(deepest, scene.render.dynamic.points.numpy()[:, 1].max() - 0.5)
    assert deepest > -0.01  # it reached the wall...
    assert deepest < 0.01  # ...and stayed within a centimetre of its face (a quarter-strength one lets it in several)


def _launches_of_one_frame(solver, state, monkeypatch) -> int:
    """Kernel launches and memsets of one frame, counted at wp.launch and wp.array.zero_ themselves."""
    import warp as wp

    calls = []
    launch, zero = wp.launch, wp.array.zero_

    def counted_launch(*args, **kwargs):
        calls.append(args[0])
        return launch(*args, **kwargs)

    def counted_zero(self):
        calls.append("zero_")
        return zero(self)

    monkeypatch.setattr(wp, "launch", counted_launch)
    monkeypatch.setattr(wp.array, "zero_", counted_zero)
    solver.use_graph = False
    solver.step(state, state)
    monkeypatch.undo()
    return len(calls)


def test_jacobi_fem_needs_a_few_launches_a_substep_whatever_the_colours(device, monkeypatch):
    """Jacobi: 2 launches per pass, 2 per substep (contacts; their end with the next prediction) and the
    frame's first prediction; Gauss-Seidel: one per colour per pass."""
    _, jacobi, state = _teapot_solver(device)
    expected = 1 + jacobi.substeps * (2 + 2 * jacobi.model.iterations)
    assert _launches_of_one_frame(jacobi, state, monkeypatch) == expected == 113
    _, gauss_seidel, state = _teapot_solver(device, solver="gauss_seidel")
    assert _launches_of_one_frame(gauss_seidel, state, monkeypatch) > 4 * 113
    _, per_object, state = _teapot_solver(device, threads_per_object=256)  # a launch a substep, then its contacts
    assert _launches_of_one_frame(per_object, state, monkeypatch) == 2 * per_object.substeps + 1 == 17


def test_a_block_per_object_moves_every_node_as_the_launches_per_pass_do(device):
    """The same arithmetic in the same order: on the CPU (one thread per object) the same state bit for
    bit, frame after frame, for teapots that fall, land and touch; on a GPU, where the two kernels'
    compilers may fuse different multiply-adds, the same to rounding."""
    runs = [_teapot_solver(device, spawn_z=(0.05, 0.2), count=3, threads_per_object=t)[1:] for t in (0, 128)]
    same = (functools.partial(np.testing.assert_allclose, rtol=1e-3, atol=1e-4) if device.is_cuda
            else np.testing.assert_array_equal)
    for _ in range(12):
        for solver, state in runs:
            solver.step(state, state)
        (a, a_state), (b, b_state) = runs
        for name in ("x", "v", "rotations"):
            same(getattr(a_state, name).numpy(), getattr(b_state, name).numpy(), err_msg=name)
        for name in ("x_prev", "multipliers", "bounds_lower", "bounds_upper"):
            same(getattr(a.scratch, name).numpy(), getattr(b.scratch, name).numpy(), err_msg=name)
    assert np.abs(runs[1][1].v.numpy()).max() > 0.1  # they moved


def test_a_block_per_object_needs_the_jacobi_solver(device):
    from simbench.errors import InputError
    from simbench.physics.deform import check_limits

    scenario = load_scenario("teapots", overrides({"physics.deformable.solver": "gauss_seidel",
                                                   "physics.deformable.threads_per_object": 64}))
    with pytest.raises(InputError, match="threads_per_object"):
        check_limits(scenario, device)


def test_teapots_collide_with_each_other(device):
    _, solver, state = _teapot_solver(device, count=2, spawn_z=(0.2, 1.0))
    for _ in range(60):
        solver.step(state, state)
    x = state.x.numpy().reshape(2, -1, 3)
    gap = cKDTree(x[0]).query(x[1])[0].min()
    assert gap > 0.5 * solver.model.contacts.radius  # nodes of different teapots do not pass through each other


def test_object_boxes_bound_each_objects_predicted_nodes(device):
    """The boxes that let a node far from every other object skip the contact query: per object, the
    min and max of its predicted nodes (against numpy), in the substep's set; a substep's end clears
    its set and, predicting the next substep, fills the other."""
    _, solver, state = _teapot_solver(device, count=3, spawn_z=(0.2, 1.0))
    solver.step(state, state)
    solver._predict(0, state)
    scratch = solver.scratch
    x = state.x.numpy().reshape(3, -1, 3)
    np.testing.assert_array_equal(scratch.bounds_lower.numpy()[0], x.min(axis=1))
    np.testing.assert_array_equal(scratch.bounds_upper.numpy()[0], x.max(axis=1))
    assert np.all(scratch.bounds_lower.numpy()[1] == np.inf) and np.all(scratch.bounds_upper.numpy()[1] == -np.inf)
    solver._finish_substep(0, True, state)
    x = state.x.numpy().reshape(3, -1, 3)
    assert np.all(scratch.bounds_lower.numpy()[0] == np.inf) and np.all(scratch.bounds_upper.numpy()[0] == -np.inf)
    np.testing.assert_array_equal(scratch.bounds_lower.numpy()[1], x.min(axis=1))
    np.testing.assert_array_equal(scratch.bounds_upper.numpy()[1], x.max(axis=1))
    solver._finish_substep(1, False, state)
    assert np.all(scratch.bounds_lower.numpy() == np.inf) and np.all(scratch.bounds_upper.numpy() == -np.inf)


def test_captured_substeps_replay_exactly_the_launched_ones(device):
    """The FEM step as a captured graph (Warp's CPU capture here, a CUDA graph on a GPU) gives the
    very state the plain launches give: same kernels, same buffers, same order."""
    states = []
    for use_graph in (False, True):
        keys = {"dynamic.spawn_min": [-0.4, -0.4, 0.2], "dynamic.spawn_max": [0.4, 0.4, 0.5]}
        scene = build_scene(load_scenario("teapots", overrides(keys, count=3)), device)
        solver = DeformableSolver(scene.physics, use_graph=use_graph)
        state = solver.make_state()
        for _ in range(12):
            solver.step(state, state)
        states.append((state.x.numpy().copy(), state.v.numpy().copy()))
    (x_plain, v_plain), (x_graph, v_graph) = states
    assert np.abs(x_plain - x_plain[0]).max() > 0.01  # they moved
    np.testing.assert_array_equal(x_graph, x_plain)
    np.testing.assert_array_equal(v_graph, v_plain)


def test_teapot_dropped_on_a_static_bunny_rests_on_it(device):
    """Static bunnies and teapots are thin-shell obstacles for the FEM. Reference: rays cast straight
    down (brute force) give the bunny's top surface under each teapot vertex; almost no vertex gets
    below it, where without the obstacle the teapot falls through to the floor."""
    import warp as wp
    from reference import brute_force_closest

    results = {}
    for with_bunny in (True, False):
        bunny = {"kind": "bunny", "material": "floor", "position": [0.0, 0.0, 0.0], "scale": 3.0}  # 0.75 m tall
        scene, solver, state = _teapot_solver(device, static=[{"kind": "floor", "material": "floor",
                                                              "size": [4.0, 4.0]}, bunny], spawn_z=(0.95, 0.95))
        if not with_bunny:
            solver.model.contacts.obstacles.meshes = wp.zeros(0, dtype=wp.uint64, device=device)
        points = scene.render.static.points.numpy().astype(np.float64)
        faces = scene.render.static.indices.numpy().reshape(-1, 3)[scene.render.static.triangle_object.numpy() == 1]
        below = 0.0
        for _ in range(35):
            solver.step(state, state)
            solver.write_vertices(state, scene.render.dynamic.points)
            v = scene.render.dynamic.points.numpy().astype(np.float64)
            above = v.copy()
            above[:, 2] = 5.0
            t, *_ = brute_force_closest(points, faces, above, np.tile([0.0, 0.0, -1.0], (len(v), 1)), np.inf)
            below = max(below, float((np.isfinite(t) & (v[:, 2] < 5.0 - t - 0.01)).mean()))
        results[with_bunny] = below, v[:, 2].min()
    assert results[True][0] < 0.1 and results[True][1] > 0.3  # on the bunny (0.75 m tall)
    assert results[False][0] > 0.5 and results[False][1] < 0.2  # through it, down towards the floor


@wp.kernel
def _track_rotations_kernel(f: wp.array(dtype=wp.mat33), steps: int, q: wp.array(dtype=wp.quat)):
    i = wp.tid()
    for _ in range(steps):
        q[i] = track_rotation(f[i], q[i])


def test_tracked_rotation_converges_to_the_polar_rotation(device):
    """The rotation tracker (Mueller et al.'s extraction, warm-started) against scipy's polar
    decomposition: deformation gradients rotated up to 60 degrees past the start, stretched by up to
    30% and sheared, one of them inverted; each step shrinks a small error about threefold."""
    from scipy.linalg import polar
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    start = Rotation.random(64, random_state=rng)
    turn = Rotation.from_rotvec(rng.normal(size=(64, 3)) * 0.6)
    stretch = np.eye(3) + rng.uniform(-0.3, 0.3, size=(64, 3, 3))
    f = (turn * start).as_matrix() @ (stretch + np.transpose(stretch, (0, 2, 1))) / 2
    f[0] = f[0] @ np.diag([1.0, 1.0, -0.2])  # inverted: the closest rotation is still a rotation
    q0 = start.as_quat()  # x y z w, as Warp's
    expected = np.stack([polar(m)[0] for m in f[1:]])
    errors = []
    for steps in (1, 2, 40):
        q = wp.array(q0.astype(np.float32), dtype=wp.quat, device=device)
        wp.launch(_track_rotations_kernel, 64, inputs=[wp.array(f.astype(np.float32), dtype=wp.mat33, device=device),
                                                       steps, q], device=device)
        r = Rotation.from_quat(q.numpy().astype(np.float64)).as_matrix()
        assert np.allclose(np.linalg.det(r), 1.0, atol=1e-5)
        errors.append(np.abs(r[1:] - expected).max())
    assert errors[2] < 1e-5
    assert errors[1] < errors[0] < np.abs(start.as_matrix()[1:] - expected).max()
