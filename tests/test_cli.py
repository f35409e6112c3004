"""Smoke tests of the commands as a user runs them: exit code, files written, what they say."""

import json
import subprocess
import sys

import imageio.v3 as iio


def _simbench(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simbench", *args], capture_output=True, text=True, timeout=timeout)


def test_render_writes_the_three_images_the_views_and_render_json(tmp_path):
    result = _simbench("render", "mirrors", "--count", "2", "--resolution", "32x18", "--device", "cpu",
                       "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    for name in ("hybrid", "ssr_only", "reference", "raydist", "depth", "normal", "albedo", "object"):
        assert iio.imread(tmp_path / f"{name}.png").shape == (18, 32, 3)
    report = json.loads((tmp_path / "render.json").read_text())
    assert report["resolution"] == [32, 18] and 0.0 < report["ssim"]["hybrid"] <= 1.0
    assert {"command", "commit", "warp", "mujoco", "date"} <= set(report)
    assert result.stderr == ""  # --device cpu: nothing said about the device, no warning from Warp


def test_table_writes_its_four_files(tmp_path):
    result = _simbench("table", "bunnies", "--counts", "2", "--frames", "1", "--warmup", "0", "--resolution", "16x9",
                       "--device", "cpu", "--implementations", "simbench", "--reference-every", "0",
                       "--set", "physics.rigid.iterations=20", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png", "table.csv", "table.json", "table.md"]
    table = json.loads((tmp_path / "table.json").read_text())
    assert [(r["objects"], r["implementation"], r["physics"]) for r in table["rows"]] == [(2, "simbench", "mujoco")]
    assert table["meta"]["settings"] == ["physics.rigid.iterations=20"]
    assert "simbench table bunnies" in table["meta"]["command"]


def test_assets_lists_both_templates():
    result = _simbench("assets", "--segments", "2")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("bunny   500 triangles") and lines[1].startswith("teapot  ")
    assert "at 2 segments per patch" in lines[1]


def test_a_bad_set_is_one_line_and_exit_2():
    result = _simbench("scene", "bunnies", "--device", "cpu", "--set", "physics.rigid.iterations=-3")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        f"simbench: error: {_scenario_path()}: physics.rigid.iterations: expected an integer in [1, 10000], got -3"]


def _scenario_path() -> str:
    from simbench.scenario import SCENARIO_DIR

    return str(SCENARIO_DIR / "bunnies.toml")
