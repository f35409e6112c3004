"""Tables as Ray tasks (`simbench table --cluster local`) and sweeps, on the CPU: the same rows as a
serial run, a killed task retried, --resume across modes, sweep files checked."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from simbench.cli import main

pytest.importorskip("ray")

TINY = ["--frames", "4", "--warmup", "1", "--resolution", "32x18", "--device", "cpu", "--reference-every", "2",
        "--implementations", "simbench,wp.Mesh"]
SAME = ("objects", "triangles_k", "dynamic_k", "implementation", "physics", "ssim_mean", "ssim_min", "rmse_mean",
        "rmse_max")  # what does not depend on timing


def _rows(folder: Path) -> list[dict]:
    return json.loads((folder / "table.json").read_text())["rows"]


def _same(rows: list[dict]) -> list[tuple]:
    return [tuple(r[k] for k in SAME) for r in rows]


@pytest.mark.slow  # a local Ray cluster starts for each table
def test_distributed_table_has_the_serial_runs_rows(tmp_path):
    assert main(["table", "bunnies", "--counts", "2,3", *TINY, "--out", str(tmp_path / "serial")]) == 0
    assert main(["table", "bunnies", "--counts", "2,3", *TINY, "--cluster", "local",
                 "--out", str(tmp_path / "ray")]) == 0
    serial, ray = _rows(tmp_path / "serial"), _rows(tmp_path / "ray")
    assert len(ray) == 4 and [r["objects"] for r in ray] == [2, 2, 3, 3]
    assert _same(ray) == _same(serial)
    for name in ("table.md", "table.csv", "plot.png"):
        assert (tmp_path / "ray" / name).stat().st_size > 0


@pytest.mark.slow  # a local Ray cluster starts for each table
def test_resume_finishes_only_the_missing_rows_across_modes(tmp_path):
    """A run that stopped after its first row, resumed in the other mode: the saved row is kept as it
    was (its timings too), the missing one measured."""
    for first, then in ((["--cluster", "local"], []), ([], ["--cluster", "local"])):
        out = tmp_path / ("ray_first" if first else "serial_first")
        assert main(["table", "bunnies", "--counts", "2", *TINY, *first, "--out", str(out)]) == 0
        before = _rows(out)
        assert main(["table", "bunnies", "--counts", "2,3", *TINY, *then, "--resume", "--out", str(out)]) == 0
        after = _rows(out)
        assert [r["objects"] for r in after] == [2, 2, 3, 3]
        assert after[:2] == before


def _measuring_workers() -> list[int]:
    """Ray workers running a row (Ray titles a worker by the task it runs)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().startswith(b"ray::_measure"):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds Ray's workers through /proc")
def test_a_row_whose_worker_is_killed_is_measured_again(tmp_path):
    out = tmp_path / "t"
    cmd = [sys.executable, "-m", "simbench", "table", "bunnies", "--counts", "2,3", *TINY, "--frames", "200",
           "--cluster", "local", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and proc.poll() is None and time.monotonic() < deadline:
        workers = _measuring_workers()
        if workers:
            killed = workers[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    _, err = proc.communicate(timeout=300)
    assert killed is not None, "no row was seen running"
    assert proc.returncode == 0, err
    assert [r["objects"] for r in _rows(out)] == [2, 2, 3, 3]


def test_sweep_writes_one_table_per_scenario_and_resolution(tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('scenarios = ["bunnies"]\ncounts = [2]\nresolutions = ["32x18", "16x9"]\n'
                     'implementations = ["simbench"]\nframes = 3\nwarmup = 0\nreference_every = 0\n')
    assert main(["sweep", str(sweep), "--device", "cpu", "--out", str(tmp_path / "out")]) == 0
    for res in ("32x18", "16x9"):
        table = json.loads((tmp_path / "out" / f"bunnies_{res}" / "table.json").read_text())
        assert table["meta"]["resolution"] == [int(v) for v in res.split("x")]
        assert [r["objects"] for r in table["rows"]] == [2]


@pytest.mark.parametrize("text, named", [
    ('scenarios = ["bunnies"]\ncounts = [2]\nresolutions = ["32x18"]\nframs = 3\n', "frams: unknown key"),
    ('scenarios = ["bunnies"]\ncounts = [-1]\nresolutions = ["32x18"]\n', "counts: expected a non-empty list"),
    ('scenarios = ["bunnies"]\ncounts = {teapot = [2]}\nresolutions = ["32x18"]\n', "counts.teapot: expected one of"),
    ('scenarios = ["bunnies"]\ncounts = [2]\nresolutions = ["32by18"]\n', "resolutions: expected WIDTHxHEIGHT"),
    ('scenarios = ["nope"]\ncounts = [2]\nresolutions = ["32x18"]\n', "toml: scenarios: 'nope': no such"),
])
def test_a_bad_sweep_file_is_one_line_naming_the_key(tmp_path, capsys, text, named):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(text)
    assert main(["sweep", str(sweep), "--device", "cpu", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err
    assert not (tmp_path / "out").exists()
