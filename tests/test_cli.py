"""Smoke tests of the commands as a user runs them: exit code, files written, what they say."""

import json
import subprocess
import sys
from html.parser import HTMLParser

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
        "simbench: error: --set physics.rigid.iterations=-3: physics.rigid.iterations: expected an integer in "
        "[1, 10000], got -3"]


VOID_TAGS = frozenset({"img", "meta", "br", "hr", "link", "input"})


class _Page(HTMLParser):
    """Collects a page's tags and image sources, and fails on a tag closed out of order."""

    def __init__(self):
        super().__init__()
        self.open, self.images, self.tags = [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.images.append(dict(attrs)["src"])
        elif tag not in VOID_TAGS:
            self.open.append(tag)

    def handle_endtag(self, tag):
        assert self.open and self.open[-1] == tag, f"</{tag}> closes {self.open[-1:]}"
        self.open.pop()


def _page(path):
    page = _Page()
    page.feed(path.read_text())
    assert page.open == [] and page.tags[0] == "html"
    return page


def test_report_of_a_run_render_and_table_is_one_valid_page_with_its_images(tmp_path):
    run, render, table = tmp_path / "run", tmp_path / "render", tmp_path / "table"
    assert _simbench("run", "bunnies", "--count", "2", "--frames", "4", "--resolution", "32x18", "--device", "cpu",
                     "--reference-every", "2", "--out", str(run)).returncode == 0
    assert _simbench("render", "bunnies", "--count", "2", "--resolution", "32x18", "--device", "cpu",
                     "--out", str(render)).returncode == 0
    assert _simbench("table", "bunnies", "--counts", "2", "--frames", "1", "--warmup", "0", "--resolution", "16x9",
                     "--device", "cpu", "--implementations", "simbench", "--reference-every", "0",
                     "--out", str(table)).returncode == 0
    # first image's kind, images: the run's animation, 2 ray distributions, the stacked times, SSIM/RMSE; the
    # render's 4 images and 4 G-buffer views; the table's plot
    expected = {run: ("image/gif", 5), render: ("image/png", 8), table: ("image/png", 1)}
    for folder, (first, count) in expected.items():
        result = _simbench("report", str(folder))
        assert result.returncode == 0, result.stderr
        page = _page(folder / "report.html")
        assert len(page.images) == count and page.images[0].startswith(f"data:{first};base64,")
        assert all(src.startswith("data:image/") for src in page.images)  # nothing outside the file
        assert "table" in page.tags
    bad = _simbench("report", str(tmp_path))
    assert bad.returncode == 2 and "expected metrics.json, render.json or table.json" in bad.stderr


def test_a_builder_the_device_lacks_is_one_line(tmp_path):
    result = _simbench("table", "bunnies", "--counts", "2", "--frames", "1", "--resolution", "16x9", "--device", "cpu",
                       "--implementations", "simbench,wp.Mesh:cubql", "--out", str(tmp_path / "t"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "simbench: error: --implementations: wp.Mesh:cubql: Warp builds cubql trees on CUDA devices only, not on cpu"]
    assert not (tmp_path / "t" / "table.json").exists()


def test_the_table_says_how_we_compare_with_the_fastest_peer(tmp_path):
    result = _simbench("table", "bunnies", "--counts", "2", "--frames", "2", "--warmup", "0", "--resolution", "16x9",
                       "--device", "cpu", "--implementations", "simbench,wp.Mesh,wp.Mesh:sah", "--reference-every", "0",
                       "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    rows = json.loads((tmp_path / "table.json").read_text())["rows"]
    fastest = min((r for r in rows if r["implementation"] != "simbench"), key=lambda r: r["mean_ms"])
    verdict = [line for line in (tmp_path / "table.md").read_text().splitlines() if line.startswith("- 2 objects")]
    assert len(verdict) == 1 and f"({fastest['implementation']}, {fastest['mean_ms']:.3f} ms)" in verdict[0]
