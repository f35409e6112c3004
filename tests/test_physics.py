import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from simbench.errors import InputError, SimulationError
from simbench.physics.coupling import Simulation
from simbench.physics.rigid import RigidSolver
from simbench.runner import run
from simbench.scenario import SCENARIO_DIR, Overrides, load_scenario, scenario_from_dict, tomllib
from simbench.scene import build_scene, posed_vertices


def _solver(device, count=10, seed=1):
    scene = build_scene(load_scenario("bunnies", Overrides(count=count, seed=seed)), device)
    return scene, RigidSolver(scene)


def test_dropped_bunnies_come_to_rest_on_the_floor_inside_the_arena(device):
    scene, solver = _solver(device)
    e0 = solver.energy()
    energies = []
    for _ in range(150):  # 150 frames x 8 substeps x 2 ms = 2.4 s
        solver.step()
        energies.append(solver.energy())
    poses = solver.write_vertices()
    v = scene.dynamic.points.numpy()
    height = scene.dynamic.template.vertices[:, 2].max()
    assert v[:, 2].min() > -0.02 * height  # penetration under 2% of a bunny's height
    floor = scene.scenario.static[0]
    assert np.all(np.abs(v[:, :2]) < np.array(floor.size) / 2)  # on the floor
    qvel = solver.world.data.qvel.reshape(-1, 6)
    assert np.abs(qvel).max() < 0.05  # at rest
    assert max(energies) <= e0 + 0.01 * abs(e0)  # contacts add no energy
    assert energies[-1] < 0.5 * e0  # and take some away
    assert np.isfinite(poses).all()


def test_device_vertices_equal_poses_times_template_and_mujocos_own_geometry(device):
    scene, solver = _solver(device, count=6)
    for _ in range(20):
        solver.step()
    poses = solver.write_vertices()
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
    m = RigidSolver(scene).world.model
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


def test_deformable_scenarios_are_refused_clearly(device):
    scene = build_scene(load_scenario("teapots", Overrides(count=2)), device)
    with pytest.raises(InputError) as err:
        Simulation(scene)
    assert err.value.key == "dynamic.kind"
    raw = tomllib.loads((SCENARIO_DIR / "teapots.toml").read_text())
    assert scenario_from_dict(raw, "t").dynamic.kind == "teapot"
