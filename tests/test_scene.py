import json
import subprocess
import sys

import numpy as np
import pytest

from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene, posed_vertices, quat_to_matrix

# The paper's Tables I and II, thousands of triangles: (objects, total, dynamic).
TABLE_I = [(5, 3.2, 2.5), (10, 5.7, 5.0), (15, 8.2, 7.5), (20, 10.7, 10.0), (25, 13.2, 12.5), (30, 15.7, 15.0)]
TABLE_II = [(5, 3.0, 2.8), (10, 5.9, 5.7), (15, 8.8, 8.6), (20, 11.6, 11.4), (25, 14.5, 14.3), (30, 17.4, 17.2)]


@pytest.mark.parametrize(("name", "table", "tolerance"), [("bunnies", TABLE_I, 0.02), ("teapots", TABLE_II, 0.04)])
def test_triangle_counts_match_the_paper(device, name, table, tolerance):
    for count, total, dynamic in table:
        scene = build_scene(load_scenario(name, Overrides(count=count)), device)
        assert scene.physics.count == count
        assert scene.num_triangles == pytest.approx(total * 1000, rel=tolerance)
        assert scene.render.dynamic.num_triangles == pytest.approx(dynamic * 1000, rel=tolerance)


@pytest.mark.parametrize("name", ["bunnies", "teapots", "reflective_bunnies", "mirrors"])
def test_scene_buffers_are_consistent(device, name):
    scene = build_scene(load_scenario(name), device)
    for lst in (scene.render.static, scene.render.dynamic):
        idx = lst.indices.numpy()
        assert idx.min() >= 0 and idx.max() < lst.num_vertices
        assert lst.triangle_material.shape[0] == lst.num_triangles == lst.triangle_object.shape[0]
        assert lst.triangle_material.numpy().max() < len(scene.render.materials.names)
    static_ids = np.unique(scene.render.static.triangle_object.numpy())
    dynamic_ids = np.unique(scene.render.dynamic.triangle_object.numpy())
    assert static_ids.tolist() == list(range(len(scene.scenario.static)))
    assert dynamic_ids.tolist() == list(range(len(static_ids), len(static_ids) + scene.physics.count))
    # Instance i owns triangles [i * T, (i + 1) * T) and vertices [i * V, (i + 1) * V).
    t, v = scene.physics.template.num_triangles, len(scene.physics.template.vertices)
    faces = scene.render.dynamic.indices.numpy().reshape(-1, 3)
    assert np.all(faces // v == np.repeat(np.arange(scene.physics.count), t)[:, None])


def test_dynamic_vertices_equal_poses_times_template(device):
    scene = build_scene(load_scenario("bunnies", Overrides(count=7)), device)
    dyn = scene.physics
    rot = quat_to_matrix(dyn.spawn_quaternions)
    assert np.einsum("nij,nkj->nik", rot, rot) == pytest.approx(np.broadcast_to(np.eye(3), rot.shape), abs=1e-12)
    template = dyn.template.vertices
    expected = np.concatenate([template @ r.T + p for r, p in zip(rot, dyn.spawn_positions)])
    assert scene.render.dynamic.points.numpy() == pytest.approx(expected, abs=1e-5)
    assert posed_vertices(template, dyn.spawn_positions, dyn.spawn_quaternions) == pytest.approx(expected)


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_spawn_is_seeded_non_overlapping_and_inside_the_region(device, seed):
    scenario = load_scenario("bunnies", Overrides(count=30, seed=seed))
    a = build_scene(scenario, device).physics
    b = build_scene(scenario, device).physics
    assert np.array_equal(a.spawn_positions, b.spawn_positions)
    template = a.template.vertices
    radius = np.linalg.norm(template - template.mean(axis=0), axis=1).max()
    centres = a.spawn_positions + np.einsum("nij,j->ni", quat_to_matrix(a.spawn_quaternions), template.mean(0))
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1) + np.eye(len(centres)) * 1e9
    assert d.min() >= 2 * radius
    sphere = next(s for s in scenario.static if s.kind == "sphere")
    assert np.linalg.norm(centres - sphere.position, axis=1).min() >= sphere.radius + radius
    lo, hi = np.array(scenario.dynamic.spawn_min), np.array(scenario.dynamic.spawn_max)
    assert np.all(centres >= lo - 0.05 * radius) and np.all(centres <= hi + 0.05 * radius)
    other = build_scene(load_scenario("bunnies", Overrides(count=30, seed=seed + 1)), device).physics
    assert not np.allclose(other.spawn_positions, a.spawn_positions)


def test_scene_json_command():
    out = subprocess.run(
        [sys.executable, "-m", "simbench", "scene", "teapots", "--count", "5", "--json", "--device", "cpu"],
        capture_output=True, text=True, check=True,
    ).stdout
    info = json.loads(out)
    assert info["scenario"] == "teapots" and info["count"] == 5
    assert info["triangles"] == {"total": 2954, "static": 194, "dynamic": 2760, "per_instance": 552}
