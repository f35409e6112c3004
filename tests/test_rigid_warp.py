"""MJWarp (physics.rigid.backend = "mujoco_warp") against MuJoCo C on the same model, on Warp's CPU device."""

import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from keys import overrides

from simbench.errors import InputError
from simbench.physics.mujoco_model import constraint_solver
from simbench.physics.registry import backend_for
from simbench.physics.rigid import MujocoSolver
from simbench.physics.rigid_warp import MujocoWarpSolver, buffer_sizes, newton_fails
from simbench.physics.rigid_warp import check_limits as mjwarp_limits
from simbench.scenario import SCENARIO_DIR, load_scenario
from simbench.scene import build_scene
from simbench.simulation import Simulation, check_limits


def _scenario(count=4, **rigid):
    keys = {"dynamic.spawn_min": [-0.6, -0.6, 0.6], "dynamic.spawn_max": [0.6, 0.6, 0.9],
            **{f"physics.rigid.{k}": v for k, v in rigid.items()}}
    return load_scenario("bunnies", overrides(keys, count=count, seed=2))


def _quat_distance(a, b):
    return np.minimum(np.abs(a - b).max(axis=1), np.abs(a + b).max(axis=1))  # q and -q are one rotation


@pytest.fixture(scope="module")
def dropped(device):
    """Both backends from the same spawn: poses in free fall (frames 1-15) and after 150 frames."""
    scenario = _scenario(sleep=False)  # the same physics on both sides: MuJoCo C would sleep by default
    c_scene, w_scene = build_scene(scenario, device), build_scene(scenario, device)
    c, w = MujocoSolver(c_scene.physics), MujocoWarpSolver(w_scene.physics)
    c_state, w_state = c.make_state(), w.make_state()
    falling = []
    for frame in range(1, 151):
        c.step(c_state, c_state)
        w.step(w_state, w_state)
        if frame <= 15:
            falling.append((c.body_poses(c_state), w.body_poses(w_state)))
        assert w.check(w_state, 1e3) is None
    c.write_vertices(c_state, c_scene.render.dynamic.points)
    w.write_vertices(w_state, w_scene.render.dynamic.points)
    return c_scene, w_scene, (c, c_state), (w, w_state), falling


def test_free_fall_agrees_with_mujoco_c(dropped):
    *_, falling = dropped
    for c_pose, w_pose in falling:  # no contact yet: only float32 against float64 rounding differs
        assert np.abs(c_pose[:, :3] - w_pose[:, :3]).max() < 1e-5
        assert _quat_distance(c_pose[:, 3:], w_pose[:, 3:]).max() < 1e-5
    assert falling[-1][0][:, 2].max() < falling[0][0][:, 2].max() - 0.1  # they did fall


def test_after_contact_both_settle_alike(dropped):
    """After impact the two contact pipelines (MJWarp's convex collision, C's) find different contact
    points, so the bunnies tumble differently and poses diverge (a few cm): compared are what both
    must share — the energy (potential and kinetic) within 1%, every bunny on the floor, penetrating
    under 2% of its height, and none far from where C puts it."""
    c_scene, w_scene, (c, c_state), (w, w_state), _ = dropped
    assert w.energy(w_state) == pytest.approx(c.energy(c_state), rel=0.01)
    height = np.ptp(c_scene.physics.template.vertices[:, 2])
    for scene in (c_scene, w_scene):
        assert scene.render.dynamic.points.numpy()[:, 2].min() > -0.02 * height
    assert np.abs(c.body_poses(c_state)[:, :2] - w.body_poses(w_state)[:, :2]).max() < 0.3 * height


def test_device_vertices_follow_mjwarps_poses(dropped):
    from simbench.scene import posed_vertices

    _, w_scene, _, (w, w_state), _ = dropped
    poses = w.body_poses(w_state)
    expected = posed_vertices(w_scene.physics.template.vertices, poses[:, :3], poses[:, 3:])
    assert np.allclose(w_scene.render.dynamic.points.numpy(), expected, atol=1e-5)


def test_buffers_are_sized_from_the_scene_or_the_keys():
    assert buffer_sizes(2000, 0, 0) == (64 + 12 * 2000, 4 * (64 + 12 * 2000))
    assert buffer_sizes(10, 500, 0) == (500, 2000)
    assert buffer_sizes(10, 500, 123) == (500, 123)


def test_auto_backend_is_mujoco_c_on_the_cpu_and_for_few_bodies(device):
    import warp as wp

    class FakeCuda:
        is_cuda = True

    assert backend_for(_scenario(count=5000), wp.get_device("cpu")).name == "mujoco"  # no GPU: MuJoCo C
    assert backend_for(_scenario(count=30), FakeCuda()).name == "mujoco"
    assert backend_for(_scenario(count=2000), FakeCuda()).name == "mujoco_warp"
    assert backend_for(_scenario(count=30, backend="mujoco_warp"), wp.get_device("cpu")).name == "mujoco_warp"


def test_mjwarps_sleep_with_another_solver_than_newton_is_refused_before_building_and_c_takes_it(device):
    with pytest.raises(InputError, match=r"physics\.rigid\.solver: .*MJWarp"):
        check_limits(_scenario(backend="mujoco_warp", sleep=True, solver="cg"), device)
    check_limits(_scenario(backend="mujoco", sleep=True, solver="cg"), device)
    world = MujocoWarpSolver(build_scene(_scenario(count=2, backend="mujoco_warp", sleep=True), device).physics).world
    assert world.model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON  # auto: Newton, which MJWarp's sleeping needs
    assert world.model.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP


def test_mjwarps_newton_is_refused_on_a_gpu_above_five_bodies_and_auto_takes_cg_there():
    """On a GPU MJWarp's Newton fails to launch once its Jacobian is sparse (rigid_warp.newton_fails):
    asked for, it is refused before anything is built (so is MJWarp's sleeping, which needs it); auto
    takes CG there, and Newton still where the Jacobian is dense and on the CPU."""
    import warp as wp

    class FakeCuda:
        is_cuda = True

    gpu, cpu = FakeCuda(), wp.get_device("cpu")
    with pytest.raises(InputError, match=r"physics\.rigid\.solver: .*fails to launch"):
        mjwarp_limits(_scenario(count=30, backend="mujoco_warp", solver="newton"), gpu)
    with pytest.raises(InputError, match=r"physics\.rigid\.sleep: .*fails to launch"):
        mjwarp_limits(_scenario(count=30, backend="mujoco_warp", sleep=True), gpu)
    mjwarp_limits(_scenario(count=5, backend="mujoco_warp", solver="newton"), gpu)  # 30 DoFs: dense
    mjwarp_limits(_scenario(count=30, backend="mujoco_warp", solver="newton"), cpu)
    assert [constraint_solver("auto", n, newton_fails=newton_fails(n, d)) for n, d in
            ((5, gpu), (6, gpu), (30, cpu))] == ["newton", "cg", "newton"]


def test_contact_buffer_overflow_stops_with_one_line_and_exit_3(device, tmp_path):
    path = SCENARIO_DIR / "bunnies.toml"
    out = tmp_path / "out"
    result = subprocess.run([sys.executable, "-m", "simbench", "run", "bunnies", "--count", "6", "--frames", "40",
                             "--resolution", "32x18", "--device", device.alias,
                             "--set", "physics.rigid.backend=mujoco_warp", "--set", "physics.rigid.nconmax=2",
                             "--out", str(out)], capture_output=True, text=True)
    assert result.returncode == 3, result.stderr
    errors = ("simbench: error", "simbench: simulation")
    lines = [line for line in result.stderr.splitlines() if line.startswith(errors)]
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert "contact buffer overflowed" in lines[0] and "physics.rigid.nconmax" in lines[0]
    assert str(path) in lines[0]
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["status"].startswith("stopped") and saved["physics"] == "mujoco_warp"
    assert 0 < len(saved["frames"]) < 40  # the frames before the overflow are kept


def test_simulation_runs_mjwarp_with_whole_frame_times_and_overlap_changes_no_image(device):
    """Overlapped, MJWarp steps the next frame while this one renders (on the CPU one after the other:
    the wall time is at least the stages' sum); the images equal those of the frames run in turn."""
    images = []
    for overlap in (True, False):
        scenario = load_scenario("bunnies", overrides({"physics.rigid.backend": "mujoco_warp",
                                                       "physics.overlap": overlap}, count=3, resolution=(32, 18)))
        sim = Simulation(build_scene(scenario, device))
        assert sim.backend.name == "mujoco_warp"
        frames = []
        for _ in range(3):
            ms = sim.step()
            stages = ms["physics"] + ms["vertices"] + ms["render"]
            assert ms["frame"] >= stages if overlap else ms["frame"] == pytest.approx(stages)
            frames.append(sim.renderer.to_numpy(sim.renderer.image).copy())
        images.append(frames)
        sim.close()
    assert not np.array_equal(images[1][0], images[1][-1])  # the bunnies fall
    for overlapped, in_turn in zip(*images):
        np.testing.assert_array_equal(overlapped, in_turn)
