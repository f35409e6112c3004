"""The frame loop: physics -> vertices -> render, `simbench run`, its metrics and its errors."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from simbench.errors import SimulationError
from simbench.runner import run
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene
from simbench.simulation import Simulation


def _run(device, tmp_path, name, frames=4, count=5, overlap=True, **kw):
    sets = (f"physics.overlap={'true' if overlap else 'false'}",)
    scene = build_scene(load_scenario("bunnies", Overrides(count=count, resolution=(64, 36), seed=3, sets=sets)),
                        device)
    return run(Simulation(scene), frames, tmp_path / name, **kw)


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
    for r in saved["frames"]:  # overlapped, the frame's wall time: on the CPU nothing runs at once, on a GPU
        stages = [r["ms"][k] for k in ("physics", "vertices", "render")]  # the host's physics runs beside the render
        least = max(stages) if device.is_cuda else sum(stages)
        assert least <= r["ms"]["frame"] <= 1.5 * sum(stages) + 5.0  # + a few host steps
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


@pytest.mark.parametrize("overlap", [False, True])
def test_injected_nan_stops_with_a_clear_error_and_keeps_the_metrics(device, tmp_path, overlap):
    """Poisoned before frame 2: the physics stepped next is frame 2's, or with overlap frame 3's (frame
    2's ran while frame 1 rendered); the error names that frame and keeps every frame before it."""
    def poison(sim):
        if sim.frame == 2:
            sim.state.data.qvel[3] = np.nan

    with pytest.raises(SimulationError) as err:
        _run(device, tmp_path, "nan", frames=6, overlap=overlap, before_frame=poison)
    bad = 3 if overlap else 2
    assert str(err.value).startswith(f"frame {bad}: object 0 (bunny): ")
    saved = json.loads((tmp_path / "nan" / "metrics.json").read_text())
    assert len(saved["frames"]) == bad and saved["status"].startswith(f"stopped: frame {bad}")
    assert len(list((tmp_path / "nan" / "frames").iterdir())) == bad


def test_overlapped_physics_draws_the_same_frames(device, tmp_path):
    """MuJoCo C stepping the next frame while this one renders changes no image and no counter; without
    overlap the frame is the sum of its stages."""
    a = _run(device, tmp_path, "a", frames=5, count=4, overlap=True)
    b = _run(device, tmp_path, "b", frames=5, count=4, overlap=False)
    for ra, rb in zip(a["frames"], b["frames"]):
        assert ra["ssr_pixels"] == rb["ssr_pixels"] and ra["raytraced_pixels"] == rb["raytraced_pixels"]
        assert rb["ms"]["frame"] == pytest.approx(rb["ms"]["physics"] + rb["ms"]["vertices"] + rb["ms"]["render"])
    import imageio.v3 as iio

    first, last = (iio.imread(tmp_path / "b" / f"frames/frame_{i:04d}.png") for i in (0, 4))
    assert not np.array_equal(first, last)  # the bunnies fall: a frame drawn a frame late would differ
    for i in range(5):
        name = f"frames/frame_{i:04d}.png"
        assert np.array_equal(iio.imread(tmp_path / "a" / name), iio.imread(tmp_path / "b" / name))


@pytest.mark.parametrize("overlap", [True, False])
def test_a_frames_time_ends_before_its_counters_are_read(device, overlap, monkeypatch):
    """The frame's wall time (overlapped) ends once its image and the physics stepped ahead are done: the
    counters' read-back, which the figures need and the frame does not, starts after it; in turn the frame
    is its stages' sum, which leaves the read-back out too."""
    sets = (f"physics.overlap={str(overlap).lower()}",)
    scenario = load_scenario("bunnies", Overrides(count=2, resolution=(16, 9), sets=sets))
    sim = Simulation(build_scene(scenario, device))
    read_at = []
    read_counters = sim.renderer.stats

    def stats():
        read_at.append(time.perf_counter())
        return read_counters()

    monkeypatch.setattr(sim.renderer, "stats", stats)
    for _ in range(2):
        ms = sim.step()
        stages = ms["physics"] + ms["vertices"] + ms["render"]
        if overlap:
            assert sim._frame_start + ms["frame"] / 1e3 <= read_at[-1]
            assert ms["frame"] >= stages  # on the CPU nothing runs at once
        else:
            assert ms["frame"] == pytest.approx(stages)
    sim.close()


def test_cli_run_exploding_state_gives_one_line_and_keeps_metrics(device, tmp_path):
    result = subprocess.run([sys.executable, "-m", "simbench", "run", "bunnies", "--count", "3", "--frames", "5",
                             "--resolution", "32x18", "--device", device.alias,
                             "--set", "physics.gravity=[0.0, 0.0, -1.0e8]",
                             "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert result.returncode == 3
    errors = ("simbench: error", "simbench: simulation")
    lines = [line for line in result.stderr.splitlines() if line.startswith(errors)]
    assert len(lines) == 1 and "frame 0: object" in lines[0] and "Traceback" not in result.stderr
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["status"].startswith("stopped")


def test_overlapped_fem_draws_the_same_frames(device):
    """The FEM stepping the next frame while this one renders (a second stream on a GPU) changes no image."""
    images = []
    for overlap in (True, False):
        sets = (f"physics.overlap={'true' if overlap else 'false'}",)
        scene = build_scene(load_scenario("teapots", Overrides(count=2, resolution=(48, 27), sets=sets)), device)
        sim = Simulation(scene)
        images.append([(sim.step(), sim.renderer.to_numpy(sim.renderer.image).copy())[1] for _ in range(3)])
        sim.close()
    assert not np.array_equal(images[1][0], images[1][-1])  # the teapots fall
    for overlapped, in_turn in zip(*images):
        np.testing.assert_array_equal(overlapped, in_turn)


def test_simulation_moves_deformable_teapots_by_the_fem(device, tmp_path):
    scene = build_scene(load_scenario("teapots", Overrides(count=2, resolution=(48, 27))), device)
    before = scene.render.dynamic.points.numpy().copy()
    report = run(Simulation(scene), 3, tmp_path / "t")
    assert report["status"] == "complete" and report["physics"] == "fem"
    fall = before[:, 2] - scene.render.dynamic.points.numpy()[:, 2]  # 3 frames of 16 ms from rest: g t^2 / 2
    assert fall.mean() == pytest.approx(0.5 * 9.81 * (3 * 8 * 0.002) ** 2, rel=0.1)


@pytest.mark.parametrize(("name", "sets"), [("bunnies", ()), ("teapots", ()),
                                            ("bunnies", ("render.reuse_static=true",))])
def test_graph_rendered_frames_equal_launched_ones(device, name, sets):
    """Frames replayed from the captured render graph see each frame's new vertices: the images of a
    moving scene equal those rendered pass by pass. Over kept static layers the replayed frames also
    give back to the static layer the tiles the objects left, as launched frames do."""
    images = []
    for render_graph in (False, True):
        scene = build_scene(load_scenario(name, Overrides(count=4, resolution=(48, 27), sets=sets)), device)
        sim = Simulation(scene, render_graph=render_graph)
        frames = []
        for _ in range(6):
            sim.step()
            frames.append(sim.renderer.to_numpy(sim.renderer.image).copy())
        images.append(frames)
    assert not np.array_equal(images[0][0], images[0][-1])  # the scene moved
    for plain, replayed in zip(*images):
        np.testing.assert_array_equal(replayed, plain)


@pytest.mark.parametrize(("name", "sets"), [("bunnies", ()), ("bunnies", ("physics.rigid.backend=mujoco_warp",)),
                                            ("teapots", ())])
def test_every_backend_steps_one_state_into_another_as_it_steps_in_place(device, name, sets):
    """step(state_in, state_out) leaves state_in as it was, and state_out holds what the in-place step
    gives (compared through the one thing every backend writes: the vertex buffer)."""
    from simbench.physics.registry import backend_for

    scene = build_scene(load_scenario(name, Overrides(count=3, seed=1, resolution=(16, 9), sets=sets)), device)
    physics = backend_for(scene.scenario, device).build(scene.physics)
    points = scene.render.dynamic.points

    def vertices(state):
        physics.write_vertices(state, points)
        return points.numpy().copy()

    state = physics.make_state()
    for _ in range(4):
        physics.step(state, state)
    before = vertices(state)
    other = physics.make_state()
    physics.step(state, other)
    np.testing.assert_array_equal(vertices(state), before)  # state_in is left as it was
    stepped = vertices(other)
    assert np.abs(stepped - before).max() > 1e-4  # the frame moved the objects
    physics.step(state, state)
    np.testing.assert_array_equal(vertices(state), stepped)
    physics.close()
