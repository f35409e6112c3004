"""The MuJoCo C backend (physics.rigid.backend = "mujoco") and the MuJoCo model every rigid backend steps."""

import subprocess
import sys

import mujoco
import numpy as np
import pytest
from keys import overrides
from scipy.spatial import cKDTree

from simbench.physics import mujoco_model, rigid
from simbench.physics.rigid import MujocoSolver
from simbench.scenario import load_scenario
from simbench.scene import build_scene, posed_vertices


def _solver(device, count=10, seed=1, rigid=None):
    keys = {f"physics.rigid.{k}": v for k, v in (rigid or {}).items()}
    scene = build_scene(load_scenario("bunnies", overrides(keys, count=count, seed=seed)), device)
    solver = MujocoSolver(scene.physics)
    return scene, solver, solver.make_state()


@pytest.mark.parametrize("constraint_solver", ["newton", "cg"])
def test_dropped_bunnies_come_to_rest_on_the_floor_inside_the_arena(device, constraint_solver):
    scene, solver, state = _solver(device, rigid={"solver": constraint_solver, "sleep": False})  # contacts kept
    assert solver.model.opt.solver == mujoco_model.SOLVERS[constraint_solver]
    e0 = solver.energy(state)
    energies = []
    for _ in range(150):  # 150 frames x 8 substeps x 2 ms = 2.4 s
        solver.step(state, state)
        energies.append(solver.energy(state))
    solver.write_vertices(state, scene.render.dynamic.points)
    v = scene.render.dynamic.points.numpy()
    height = scene.physics.template.vertices[:, 2].max()
    assert v[:, 2].min() > -0.02 * height  # penetration under 2% of a bunny's height
    data = state.data
    assert data.ncon > 0 and -data.contact.dist[: data.ncon].min() < 0.02 * height  # bunny-bunny contacts too
    floor = scene.scenario.static[0]
    assert np.all(np.abs(v[:, :2]) < np.array(floor.size) / 2)  # on the floor
    qvel = data.qvel.reshape(-1, 6)
    assert np.abs(qvel).max() < 0.05  # at rest
    assert max(energies) <= e0 + 0.01 * abs(e0)  # contacts add no energy
    assert energies[-1] < 0.5 * e0  # and take some away
    assert solver.check(state, 1e3) is None


def test_sleeping_bunnies_come_to_rest_and_then_stay_exactly_still(device):
    """With MuJoCo's sleeping islands the pile rests as the awake one does (the checks above), every body
    falls asleep (its velocity zero, its pose frozen) and with sleep off none does."""
    scene, solver, state = _solver(device, rigid={"sleep": True, "solver": "cg"})  # MuJoCo C sleeps with CG too
    data = state.data
    e0 = solver.energy(state)
    for _ in range(300):
        solver.step(state, state)
        assert solver.energy(state) <= e0 + 0.01 * abs(e0)
    assert data.ntree_awake == 0 and np.all(data.tree_asleep >= 0) and not data.qvel.any()
    resting = data.qpos.copy()
    for _ in range(5):
        solver.step(state, state)
    np.testing.assert_array_equal(data.qpos, resting)
    solver.write_vertices(state, scene.render.dynamic.points)
    v = scene.render.dynamic.points.numpy()
    height = scene.physics.template.vertices[:, 2].max()
    assert v[:, 2].min() > -0.02 * height
    assert np.all(np.abs(v[:, :2]) < np.array(scene.scenario.static[0].size) / 2)
    assert solver.check(state, 1e3) is None
    _, awake, awake_state = _solver(device, rigid={"sleep": False})
    for _ in range(300):
        awake.step(awake_state, awake_state)
    assert awake_state.data.ntree_awake == awake.model.ntree


def test_auto_sleep_is_for_mujoco_c_up_to_a_hundred_bodies_and_never_for_mjwarp():
    sleeping = mujoco_model.sleeping
    assert [sleeping("auto", "mujoco", n) for n in (1, 100, 101, 2000)] == [True, True, False, False]
    assert not sleeping("auto", "mujoco_warp", 5)
    assert sleeping(True, "mujoco_warp", 500) and not sleeping(False, "mujoco", 5)
    assert mujoco_model.constraint_solver("auto", 500, newton_required=True) == "newton"  # MJWarp's sleep needs it


def test_auto_solver_is_newton_up_to_a_hundred_bodies_then_cg_and_iterations_reach_mujoco(device):
    solver_for = mujoco_model.constraint_solver
    assert [solver_for("auto", n) for n in (1, 100, 101, 2000)] == ["newton", "newton", "cg", "cg"]
    assert solver_for("pgs", 5) == "pgs"
    _, solver, _ = _solver(device, count=3, rigid={"solver": "pgs", "iterations": 7})
    assert (solver.model.opt.solver, solver.model.opt.iterations) == (mujoco.mjtSolver.mjSOL_PGS, 7)
    assert _solver(device, count=3)[1].model.opt.iterations == 20  # the scenarios' cap, not MuJoCo's 100


def test_device_vertices_equal_poses_times_template_and_mujocos_own_geometry(device):
    scene, solver, state = _solver(device, count=6)
    for _ in range(20):
        solver.step(state, state)
    solver.write_vertices(state, scene.render.dynamic.points)
    poses = solver.body_poses(state)
    v = scene.render.dynamic.points.numpy()
    expected = posed_vertices(scene.physics.template.vertices, poses[:, :3], poses[:, 3:])
    assert np.allclose(v, expected, atol=1e-5)
    # MuJoCo's own: each geom's mesh vertices (re-centred by MuJoCo) through geom_xpos / geom_xmat
    m, d = solver.model, state.data
    nv = len(scene.physics.template.vertices)
    for i, body in enumerate(solver.world.body_ids):
        g = int(np.nonzero(m.geom_bodyid == body)[0][0])
        mesh = m.geom_dataid[g]
        local = m.mesh_vert[m.mesh_vertadr[mesh]: m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        world = local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        assert cKDTree(v[i * nv:(i + 1) * nv]).query(world)[0].max() < 1e-5


def test_mujoco_geoms_match_the_rendered_static_list(device):
    scene = build_scene(load_scenario("mirrors"), device)
    m = MujocoSolver(scene.physics).model
    sphere = next(o for o in scene.scenario.static if o.kind == "sphere")
    g = next(i for i in range(m.ngeom) if m.geom_type[i] == mujoco.mjtGeom.mjGEOM_SPHERE)
    assert m.geom_size[g][0] == pytest.approx(sphere.radius)
    assert m.geom_pos[g] == pytest.approx(sphere.position)
    assert (m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE).sum() == 1
    assert (m.geom_type == mujoco.mjtGeom.mjGEOM_BOX).sum() == 1 + scene.scenario.static[2].slices  # walls


def test_mujoco_thread_pool_gives_the_single_threaded_state(device):
    states = []
    for threads in (1, 3):
        _, solver, state = _solver(device, count=12, rigid={"threads": threads})
        assert solver.threads == threads
        for _ in range(40):
            solver.step(state, state)
        states.append(state.data.qpos.copy())
    np.testing.assert_array_equal(states[0], states[1])
    assert rigid.thread_count(0, 30) == 1 and rigid.thread_count(4, 30) == 4  # auto: no pool for a few bodies


def test_cli_run_past_mujocos_body_limit_is_one_line_and_exit_2_before_building(tmp_path):
    result = subprocess.run([sys.executable, "-m", "simbench", "run", "bunnies", "--count", "100000", "--frames", "1",
                             "--device", "cpu", "--out", str(tmp_path / "out")], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("simbench: error: ") and "--count: dynamic.count" in lines[-1]  # the option set it
    assert "at most 65532" in lines[-1] and not (tmp_path / "out").exists()
