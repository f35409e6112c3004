import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from simbench.errors import SimulationError
from simbench.physics import rigid
from simbench.physics.deform import DeformableSolver, colour_tets
from simbench.physics.rigid import MujocoSolver
from simbench.runner import run
from simbench.scenario import SCENARIO_DIR, Overrides, load_scenario, scenario_from_dict, tomllib
from simbench.scene import build_scene, posed_vertices
from simbench.simulation import Simulation


def _solver(device, count=10, seed=1, rigid=None):
    raw = tomllib.loads((SCENARIO_DIR / "bunnies.toml").read_text())
    raw["physics"]["rigid"] = rigid or {}
    scenario = scenario_from_dict(raw, "bunnies.toml", Overrides(count=count, seed=seed))
    scene = build_scene(scenario, device)
    return scene, MujocoSolver(scene)


@pytest.mark.parametrize("constraint_solver", ["newton", "cg"])
def test_dropped_bunnies_come_to_rest_on_the_floor_inside_the_arena(device, constraint_solver):
    scene, solver = _solver(device, rigid={"solver": constraint_solver})
    assert solver.world.model.opt.solver == rigid.SOLVERS[constraint_solver]
    e0 = solver.energy()
    energies = []
    for _ in range(150):  # 150 frames x 8 substeps x 2 ms = 2.4 s
        solver.step()
        energies.append(solver.energy())
    solver.write_vertices()
    v = scene.dynamic.points.numpy()
    height = scene.dynamic.template.vertices[:, 2].max()
    assert v[:, 2].min() > -0.02 * height  # penetration under 2% of a bunny's height
    floor = scene.scenario.static[0]
    assert np.all(np.abs(v[:, :2]) < np.array(floor.size) / 2)  # on the floor
    qvel = solver.world.data.qvel.reshape(-1, 6)
    assert np.abs(qvel).max() < 0.05  # at rest
    assert max(energies) <= e0 + 0.01 * abs(e0)  # contacts add no energy
    assert energies[-1] < 0.5 * e0  # and take some away
    assert solver.check(1e3) is None


def test_auto_solver_is_newton_up_to_a_hundred_bodies_then_cg_and_iterations_reach_mujoco(device):
    assert [rigid.constraint_solver("auto", n) for n in (1, 100, 101, 2000)] == ["newton", "newton", "cg", "cg"]
    assert rigid.constraint_solver("pgs", 5) == "pgs"
    _, solver = _solver(device, count=3, rigid={"solver": "pgs", "iterations": 7})
    assert (solver.world.model.opt.solver, solver.world.model.opt.iterations) == (mujoco.mjtSolver.mjSOL_PGS, 7)


def test_device_vertices_equal_poses_times_template_and_mujocos_own_geometry(device):
    scene, solver = _solver(device, count=6)
    for _ in range(20):
        solver.step()
    solver.write_vertices()
    poses = solver.body_poses()
    v = scene.dynamic.points.numpy()
    expected = posed_vertices(scene.dynamic.template.vertices, poses[:, :3], poses[:, 3:])
    assert np.allclose(v, expected, atol=1e-5)
    # MuJoCo's own: each geom's mesh vertices (re-centred by MuJoCo) through geom_xpos / geom_xmat
    m, d = solver.world.model, solver.world.data
    nv = len(scene.dynamic.template.vertices)
    for i, body in enumerate(solver.world.body_ids):
        g = int(np.nonzero(m.geom_bodyid == body)[0][0])
        mesh = m.geom_dataid[g]
        local = m.mesh_vert[m.mesh_vertadr[mesh]: m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        world = local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        assert cKDTree(v[i * nv:(i + 1) * nv]).query(world)[0].max() < 1e-5


def test_mujoco_geoms_match_the_rendered_static_list(device):
    scene = build_scene(load_scenario("mirrors"), device)
    m = MujocoSolver(scene).world.model
    sphere = next(o for o in scene.scenario.static if o.kind == "sphere")
    g = next(i for i in range(m.ngeom) if m.geom_type[i] == mujoco.mjtGeom.mjGEOM_SPHERE)
    assert m.geom_size[g][0] == pytest.approx(sphere.radius)
    assert m.geom_pos[g] == pytest.approx(sphere.position)
    assert (m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE).sum() == 1
    assert (m.geom_type == mujoco.mjtGeom.mjGEOM_BOX).sum() == 1 + scene.scenario.static[2].slices  # walls


def _run(device, tmp_path, name, frames=4, count=5, **kw):
    scene = build_scene(load_scenario("bunnies", Overrides(count=count, resolution=(64, 36), seed=3)), device)
    return run(Simulation(scene), frames, tmp_path / name, progress=False, **kw)


def test_run_writes_frames_and_metrics_and_is_reproducible(device, tmp_path):
    a = _run(device, tmp_path, "a", reference_every=2)
    b = _run(device, tmp_path, "b", reference_every=2)
    assert a["status"] == "complete" and len(a["frames"]) == 4
    for name in ("a", "b"):
        written = sorted(p.name for p in (tmp_path / name / "frames").iterdir())
        assert written == [f"frame_{i:04d}.png" for i in range(4)]
        assert sorted(p.name for p in (tmp_path / name / "raydist").iterdir()) == ["frame_0000.png", "frame_0002.png"]
    saved = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert {"scenario", "count", "device", "resolution", "triangles", "frames", "summary"} <= set(saved)
    rec = saved["frames"][0]
    assert {"physics", "vertices", "refit", "raster", "ssr", "raytrace", "compose", "render", "frame"} <= set(rec["ms"])
    for r in saved["frames"]:  # the whole frame: no less than its slowest stage, no more than all of them
        stages = [r["ms"][k] for k in ("physics", "vertices", "render")]
        assert max(stages) <= r["ms"]["frame"] <= sum(stages) * (1 + 1e-9)
    assert saved["physics"] == "mujoco" and {"physics_ms", "vertices_ms", "render_ms"} <= set(saved["summary"])
    assert "ssim" in rec and "ssim" not in saved["frames"][1]
    assert set(saved["summary"]["frame_ms"]) == {"mean", "std", "min", "max"}
    assert saved["summary"]["ssim"]["min"] > 0.98
    deterministic = ["ssr_pixels", "raytraced_pixels", "rays_per_bounce", "ssim", "rmse"]
    for ra, rb in zip(a["frames"], b["frames"]):
        assert all(ra.get(k) == rb.get(k) for k in deterministic)
    import imageio.v3 as iio

    for i in range(4):
        name = f"frames/frame_{i:04d}.png"
        assert np.array_equal(iio.imread(tmp_path / "a" / name), iio.imread(tmp_path / "b" / name))


def test_injected_nan_stops_with_a_clear_error_and_keeps_the_metrics(device, tmp_path):
    def poison(sim):
        if sim.frame == 2:
            sim.physics.world.data.qvel[3] = np.nan

    with pytest.raises(SimulationError) as err:
        _run(device, tmp_path, "nan", frames=6, before_frame=poison)
    assert str(err.value).startswith("frame 2: object 0 (bunny): ")
    saved = json.loads((tmp_path / "nan" / "metrics.json").read_text())
    assert len(saved["frames"]) == 2 and saved["status"].startswith("stopped: frame 2")
    assert len(list((tmp_path / "nan" / "frames").iterdir())) == 2


def test_cli_run_past_mujocos_body_limit_is_one_line_and_exit_2_before_building(tmp_path):
    result = subprocess.run([sys.executable, "-m", "simbench", "run", "bunnies", "--count", "100000", "--frames", "1",
                             "--device", "cpu", "--out", str(tmp_path / "out")], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("simbench: error: ") and "bunnies.toml: dynamic.count" in lines[-1]
    assert "at most 65532" in lines[-1] and not (tmp_path / "out").exists()


def test_mujoco_thread_pool_gives_the_single_threaded_state(device):
    states = []
    for threads in (1, 3):
        _, solver = _solver(device, count=12, rigid={"threads": threads})
        assert solver.threads == threads
        for _ in range(40):
            solver.step()
        states.append(solver.world.data.qpos.copy())
    np.testing.assert_array_equal(states[0], states[1])
    assert rigid.thread_count(0, 30) == 1 and rigid.thread_count(4, 30) == 4  # auto: no pool for a few bodies


def test_cli_run_exploding_state_gives_one_line_and_keeps_metrics(tmp_path):
    raw = tomllib.loads((SCENARIO_DIR / "bunnies.toml").read_text())
    path = tmp_path / "boom.toml"
    text = (SCENARIO_DIR / "bunnies.toml").read_text()
    text = text.replace("[physics]\n", "[physics]\ngravity = [0.0, 0.0, -1.0e8]\n")
    path.write_text(text)
    assert "gravity" not in raw["physics"]
    result = subprocess.run([sys.executable, "-m", "simbench", "run", str(path), "--count", "3", "--frames", "5",
                             "--resolution", "32x18", "--device", "cpu", "--out", str(tmp_path / "out")],
                            capture_output=True, text=True)
    assert result.returncode == 3
    lines = [line for line in result.stderr.splitlines() if line.startswith("simbench:")]
    assert len(lines) == 1 and "frame 0: object" in lines[0] and "Traceback" not in result.stderr
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["status"].startswith("stopped")


def _teapot_solver(device, static=None, spawn_z=(0.3, 0.3), count=1, solver="jacobi"):
    raw = tomllib.loads((SCENARIO_DIR / "teapots.toml").read_text())
    raw["dynamic"].update(count=count, spawn_min=[-0.2, -0.2, spawn_z[0]], spawn_max=[0.2, 0.2, spawn_z[1]])
    raw["physics"]["deformable"]["solver"] = solver
    raw["static"] = static or [{"kind": "floor", "material": "floor", "size": [4.0, 4.0]}]
    scene = build_scene(scenario_from_dict(raw, "teapots.toml"), device)
    return scene, DeformableSolver(scene)


def _shape_error(template, points):
    """RMS distance after the best rigid fit (Kabsch): what deformation is left."""
    a, b = template - template.mean(0), points - points.mean(0)
    u, _, vt = np.linalg.svd(b.T @ a)
    r = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
    return float(np.sqrt(((a @ r.T - b) ** 2).sum(1).mean()))


def test_lattice_embeds_the_surface_exactly(device):
    scene, solver = _teapot_solver(device)
    lat = solver.lattice
    assert lat.surface_weights.min() >= -1e-12 and np.allclose(lat.surface_weights.sum(1), 1)
    rebuilt = np.einsum("vk,vkj->vj", lat.surface_weights, lat.nodes[lat.tets[lat.surface_tet]])
    assert np.allclose(rebuilt, scene.dynamic.template.vertices, atol=1e-9)
    rest = lat.nodes[lat.tets]
    volume = np.linalg.det(np.stack([rest[:, k] - rest[:, 0] for k in (1, 2, 3)], axis=2)) / 6
    assert np.allclose(np.abs(volume), (scene.scenario.physics.deformable.cell_size ** 3) / 6)
    # colours: no two tetrahedra of a colour share a node
    for colour in colour_tets(lat.tets):
        nodes = lat.tets[colour].reshape(-1)
        assert len(np.unique(nodes)) == len(nodes)
    solver.write_vertices()
    assert np.allclose(scene.dynamic.points.numpy(), posed_vertices(
        scene.dynamic.template.vertices, scene.dynamic.spawn_positions, scene.dynamic.spawn_quaternions), atol=1e-5)


@pytest.mark.parametrize("fem_solver", ["jacobi", "gauss_seidel"])
def test_dropped_teapot_deforms_on_impact_and_returns_to_its_rest_shape(device, fem_solver):
    scene, solver = _teapot_solver(device, spawn_z=(0.3, 0.3), solver=fem_solver)
    template = scene.dynamic.template.vertices
    height = template[:, 2].max()
    peak = 0.0
    for _ in range(70):
        solver.step()
        peak = max(peak, float(np.median(solver.strain())))
    solver.write_vertices()
    p = scene.dynamic.points.numpy()
    assert peak > 0.02  # it deformed on impact
    assert np.median(solver.strain()) < 0.3 * peak
    assert _shape_error(template, p) < 0.01 * height  # elastic: back close to its rest shape
    assert p[:, 2].min() > -0.02 * height  # and on the floor, not in it
    assert solver.check(1e3) is None


@pytest.mark.parametrize("fem_solver", ["jacobi", "gauss_seidel"])
def test_teapot_resting_on_the_floor_stays_still(device, fem_solver):
    scene, solver = _teapot_solver(device, spawn_z=(0.0, 0.0), solver=fem_solver)
    solver.write_vertices()
    start = scene.dynamic.points.numpy().copy()
    lowest = start[:, 2].min()
    solver.x.assign(solver.x.numpy() - [0.0, 0.0, lowest])  # exactly touching the floor
    solver.write_vertices()
    start = scene.dynamic.points.numpy().copy()
    height = scene.dynamic.template.vertices[:, 2].max()
    for _ in range(40):  # it settles under its own weight...
        solver.step()
    solver.write_vertices()
    settled = scene.dynamic.points.numpy().copy()
    assert np.linalg.norm(settled - start, axis=1).max() < 0.05 * height
    for _ in range(30):  # ...then stays still: no drift, no jitter
        solver.step()
    solver.write_vertices()
    assert np.linalg.norm(scene.dynamic.points.numpy() - settled, axis=1).max() < 0.004 * height
    assert np.abs(solver.v.numpy()).max() < 0.02


@pytest.mark.parametrize("wall", [
    {"kind": "wall", "material": "floor", "position": [0.0, 0.5, 0.0], "size": [3.0, 1.0]},
    {"kind": "curved_wall", "material": "floor", "position": [0.0, 0.5, 0.0], "radius": 1.0, "arc": 90.0,
     "size": [1.0, 1.0], "slices": 12},
])
def test_teapot_thrown_at_a_wall_stays_in_front_of_it(device, wall):
    static = [{"kind": "floor", "material": "floor", "size": [4.0, 4.0]}, wall]
    scene, solver = _teapot_solver(device, static=static, spawn_z=(0.05, 0.05))
    solver.v.assign(np.tile([0.0, 6.0, 0.0], (solver.x.shape[0], 1)).astype(np.float32))  # towards the wall
    for _ in range(30):
        solver.step()
    solver.write_vertices()
    assert scene.dynamic.points.numpy()[:, 1].max() < 0.5 + 0.01  # the wall's front face is at y = 0.5


def _launches_of_one_frame(solver, monkeypatch) -> int:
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
    solver.step()
    monkeypatch.undo()
    return len(calls)


def test_jacobi_fem_needs_a_few_launches_a_substep_whatever_the_colours(device, monkeypatch):
    """Jacobi: 2 launches per pass + 4 per substep; Gauss-Seidel: one per colour per pass."""
    _, jacobi = _teapot_solver(device)
    _, gauss_seidel = _teapot_solver(device, solver="gauss_seidel")
    assert _launches_of_one_frame(jacobi, monkeypatch) == jacobi.substeps * (4 + 2 * jacobi.iterations) == 128
    assert _launches_of_one_frame(gauss_seidel, monkeypatch) > 4 * 128


def test_teapots_collide_with_each_other(device):
    _, solver = _teapot_solver(device, count=2, spawn_z=(0.2, 1.0))
    for _ in range(60):
        solver.step()
    x = solver.x.numpy().reshape(2, -1, 3)
    gap = cKDTree(x[0]).query(x[1])[0].min()
    assert gap > 0.5 * solver.contact_radius  # nodes of different teapots do not pass through each other


def test_simulation_runs_deformable_teapots(device, tmp_path):
    scene = build_scene(load_scenario("teapots", Overrides(count=2, resolution=(48, 27))), device)
    report = run(Simulation(scene), 3, tmp_path / "t", progress=False)
    assert report["status"] == "complete" and report["frames"][-1]["ms"]["physics"] >= 0


def test_captured_substeps_replay_exactly_the_launched_ones(device):
    """The FEM step as a captured graph (Warp's CPU capture here, a CUDA graph on a GPU) gives the
    very state the plain launches give: same kernels, same buffers, same order."""
    states = []
    for use_graph in (False, True):
        raw = tomllib.loads((SCENARIO_DIR / "teapots.toml").read_text())
        raw["dynamic"].update(count=3, spawn_min=[-0.4, -0.4, 0.2], spawn_max=[0.4, 0.4, 0.5])
        scene = build_scene(scenario_from_dict(raw, "teapots.toml"), device)
        solver = DeformableSolver(scene, use_graph=use_graph)
        for _ in range(12):
            solver.step()
        states.append((solver.x.numpy().copy(), solver.v.numpy().copy()))
    (x_plain, v_plain), (x_graph, v_graph) = states
    assert np.abs(x_plain - x_plain[0]).max() > 0.01  # they moved
    np.testing.assert_array_equal(x_graph, x_plain)
    np.testing.assert_array_equal(v_graph, v_plain)


@pytest.mark.parametrize("name", ["bunnies", "teapots"])
def test_graph_rendered_frames_equal_launched_ones(device, name):
    """Frames replayed from the captured render graph see each frame's new vertices: the images of a
    moving scene equal those rendered pass by pass."""
    images = []
    for render_graph in (False, True):
        scene = build_scene(load_scenario(name, Overrides(count=4, resolution=(48, 27))), device)
        sim = Simulation(scene, render_graph=render_graph)
        frames = []
        for _ in range(4):
            sim.step()
            frames.append(sim.renderer.to_numpy(sim.renderer.image).copy())
        images.append(frames)
    assert not np.array_equal(images[0][0], images[0][-1])  # the scene moved
    for plain, replayed in zip(*images):
        np.testing.assert_array_equal(replayed, plain)


def test_teapot_dropped_on_a_static_bunny_rests_on_it(device):
    """Static bunnies and teapots are thin-shell obstacles for the FEM. Reference: rays cast straight
    down (brute force) give the bunny's top surface under each teapot vertex; almost no vertex gets
    below it, where without the obstacle the teapot falls through to the floor."""
    import warp as wp
    from reference import brute_force_closest

    results = {}
    for with_bunny in (True, False):
        bunny = {"kind": "bunny", "material": "floor", "position": [0.0, 0.0, 0.0], "scale": 3.0}  # 0.75 m tall
        scene, solver = _teapot_solver(device, static=[{"kind": "floor", "material": "floor", "size": [4.0, 4.0]},
                                                       bunny], spawn_z=(0.95, 0.95))
        if not with_bunny:
            solver.obstacles.meshes = wp.zeros(0, dtype=wp.uint64, device=device)
        points = scene.static.points.numpy().astype(np.float64)
        faces = scene.static.indices.numpy().reshape(-1, 3)[scene.static.triangle_object.numpy() == 1]
        below = 0.0
        for _ in range(35):
            solver.step()
            solver.write_vertices()
            v = scene.dynamic.points.numpy().astype(np.float64)
            above = v.copy()
            above[:, 2] = 5.0
            t, *_ = brute_force_closest(points, faces, above, np.tile([0.0, 0.0, -1.0], (len(v), 1)), np.inf)
            below = max(below, float((np.isfinite(t) & (v[:, 2] < 5.0 - t - 0.01)).mean()))
        results[with_bunny] = below, v[:, 2].min()
    assert results[True][0] < 0.1 and results[True][1] > 0.3  # on the bunny (0.75 m tall)
    assert results[False][0] > 0.5 and results[False][1] < 0.2  # through it, down towards the floor
