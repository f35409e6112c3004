import csv
import json

import pytest

from simbench.errors import InputError
from simbench.scenario import Overrides
from simbench.table import CSV_COLUMNS, TableSpec, run_table


def _table(device, out, counts, sets=(), frames=3, **kw):
    spec = TableSpec("bunnies", Overrides(resolution=(32, 18), sets=sets), counts, ["simbench", "rebuild", "wp.Mesh"],
                     frames=frames, warmup=1, reference_every=1)
    return run_table(spec, device, out, progress=False, **kw)


def test_table_writes_every_file_with_the_papers_columns_and_counts(device, tmp_path):
    table = _table(device, tmp_path, [5, 10])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png", "table.csv", "table.json", "table.md"]
    rows = table["rows"]
    assert [(r["objects"], r["implementation"]) for r in rows] == [
        (5, "simbench"), (5, "rebuild"), (5, "wp.Mesh"), (10, "simbench"), (10, "rebuild"), (10, "wp.Mesh")]
    for r in rows:  # Table I: 3.2K / 2.5K and 5.7K / 5.0K triangles
        total, dynamic = {5: (3.2, 2.5), 10: (5.7, 5.0)}[r["objects"]]
        assert r["triangles_k"] == pytest.approx(total, rel=0.02) and r["dynamic_k"] == pytest.approx(dynamic)
        assert r["min_ms"] <= r["mean_ms"] <= r["max_ms"] and r["std_ms"] >= 0
        assert r["paper_cuda_ms"] == {5: 15.2, 10: 18.4}[r["objects"]]
        assert r["speedup_vs_optix"] == pytest.approx(r["paper_optix_ms"] / r["mean_ms"])
        assert 0.9 < r["ssim_min"] <= 1.0
        # MuJoCo C overlapped: each implementation draws first (and is timed whole) in one of the 3 frames
        assert r["physics"] == "mujoco" and r["overlap"] and r["frame_std_ms"] == 0
        assert r["frame_speedup_vs_cuda"] == pytest.approx(r["paper_cuda_ms"] / r["frame_ms"])
        # the frame timed whole holds one of this implementation's renders (and on the CPU its stages in turn)
        stages = r["physics_ms"] + r["vertices_ms"] + r["max_ms"]
        assert r["min_ms"] <= r["frame_ms"] <= 1.5 * stages + 5.0  # + the read-back, a few host steps
        # beside our full frame, the frame over the kept static layers and answers (render.reuse_static)
        cached = r["implementation"] == "simbench"
        assert (r.get("cached_mean_ms", 0) > 0 and r["cached_ssim_mean"] > 0.9) if cached else "cached_mean_ms" not in r
    # one simulation drawn by all three: the same images whatever the structure (but where two structures
    # break a hit tie between triangles differently: one pixel of these 576 moves SSIM in the 4th decimal)
    for count in (5, 10):
        ssims = [r["ssim_mean"] for r in rows if r["objects"] == count]
        assert max(ssims) - min(ssims) < 2e-3
    with open(tmp_path / "table.csv") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == CSV_COLUMNS and len(list(reader)) == 6
    md = (tmp_path / "table.md").read_text()
    assert "| # objects | triangles (x10^3) | dynamic triangles (x10^3) | render mean +- std (ms)" in md
    assert "| physics (ms) | vertices (ms) | frame (ms) |" in md and "*frame* = physics + vertices + render" in md
    assert "| mujoco, overlapped |" in md and "| cached render (ms) |" in md
    assert "paper CUDA" in md and "paper OptiX" in md
    meta = json.loads((tmp_path / "table.json").read_text())["meta"]
    assert {"device", "warp", "mujoco", "mujoco_warp", "resolution", "date", "commit"} <= set(meta)
    assert (tmp_path / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_without_overlap_the_frame_is_its_stages_one_after_another(device, tmp_path):
    rows = _table(device, tmp_path, [5], sets=("physics.overlap=false",))["rows"]
    for r in rows:
        assert not r["overlap"]
        assert r["frame_ms"] == pytest.approx(r["physics_ms"] + r["vertices_ms"] + r["mean_ms"])
        assert r["frame_speedup_vs_cuda"] < r["speedup_vs_cuda"]


def test_an_implementation_that_never_drew_first_has_no_overlapped_frame(device, tmp_path):
    rows = _table(device, tmp_path, [5], frames=2)["rows"]  # frames 1 and 2 of 3: rebuild and wp.Mesh first
    assert [r["frame_ms"] is None for r in rows] == [True, False, False]
    assert "| mujoco, overlapped | " in (tmp_path / "table.md").read_text()


def test_resume_skips_finished_rows(device, tmp_path):
    first = _table(device, tmp_path, [5])
    again = _table(device, tmp_path, [5, 10], resume=True)
    assert again["rows"][:3] == first["rows"]  # kept as measured, not measured again
    assert [r["objects"] for r in again["rows"]] == [5, 5, 5, 10, 10, 10]


def test_resume_adds_missing_implementations_of_a_count(device, tmp_path):
    run_table(TableSpec("bunnies", Overrides(resolution=(32, 18)), [5], ["wp.Mesh"], frames=3, warmup=1), device,
              tmp_path, progress=False)
    first = json.loads((tmp_path / "table.json").read_text())["rows"]
    again = _table(device, tmp_path, [5], resume=True)
    assert [r["implementation"] for r in again["rows"]] == ["simbench", "rebuild", "wp.Mesh"]
    assert again["rows"][2] == first[0]


def test_resume_refuses_a_different_setup(device, tmp_path):
    _table(device, tmp_path, [5])
    with pytest.raises(InputError) as err:
        run_table(TableSpec("bunnies", Overrides(resolution=(48, 27)), [5], ["simbench"], frames=2, warmup=1), device,
                  tmp_path, resume=True, progress=False)
    assert err.value.key == "meta.resolution"
