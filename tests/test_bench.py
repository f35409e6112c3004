import copy
import json
import subprocess
import sys

import pytest

from simbench import bench


@pytest.fixture(scope="module")
def current(device):
    return bench.run_suite("ci", device, repeats=3)


def test_figures_equal_the_committed_baseline_and_a_run_equals_itself(current):
    baseline = json.loads(bench.baseline_path("ci").read_text())
    assert {n: c["figures"] for n, c in current["cases"].items()} == {n: c["figures"] for n, c in
                                                                      baseline["cases"].items()}
    _, status = bench.compare(current, current)
    assert set(status.values()) == {"unchanged"} and bench.verdict(status) == "no change"
    for case in current["cases"].values():  # the band comes from the baseline's spread of repeats
        assert len(case["ratios"]) == 3 and case["noise"] == bench.spread(case["ratios"])
        assert bench.band(case) == max(bench.MIN_BAND, bench.NOISE_FACTOR * case["noise"])


def test_an_edited_baseline_names_every_case_that_differs(current):
    def ratio(case, factor):
        case["time_ratio"] *= factor
        case["noise"] = 0.0

    edited = copy.deepcopy(current)
    del edited["cases"]["mirrors"]  # run, not in the baseline: new (reported, not failing)
    ratio(edited["cases"]["bunnies-5"], 3.0)  # the run is 3x faster than the baseline
    ratio(edited["cases"]["teapots-2"], 1 / 3)  # the run is 3x slower
    _, status = bench.compare(current, edited)
    assert status == {"bunnies-5": "faster", "teapots-2": "slower", "mirrors": "new", "bunnies-5-kept": "unchanged"}
    assert bench.verdict(status).startswith("REGRESSION: ") and "slower: teapots-2" in bench.verdict(status)
    assert "faster: bunnies-5" in bench.verdict(status)

    figures = copy.deepcopy(current)
    figures["cases"]["mirrors"]["figures"]["raytraced_pixels"] += 1
    fewer = copy.deepcopy(current)
    del fewer["cases"]["teapots-2"]
    lines, status = bench.compare(fewer, figures)  # a figure changed, a case not run
    assert status == {"bunnies-5": "unchanged", "mirrors": "changed", "teapots-2": "missing",
                      "bunnies-5-kept": "unchanged"}
    assert any("raytraced_pixels" in line and "CHANGED" in line for line in lines)
    assert bench.verdict(status) == "REGRESSION: changed: mirrors; missing: teapots-2"


def test_each_fastest_frame_lies_between_its_slowest_stage_and_its_stages_one_after_another(current):
    for case in current["cases"].values():
        assert len(case["fastest_frames"]) == 3
        for ms in case["fastest_frames"]:
            stages = [ms["physics"], ms["vertices"], ms["render"]]
            assert max(stages) <= ms["frame"] <= 1.5 * sum(stages) + 5.0  # + the read-back, a few host steps
        assert case["frame_ms"] == min(f["frame"] for f in case["fastest_frames"])


def test_a_faster_case_is_reported_and_does_not_fail():
    status = {"bunnies-5": "faster", "teapots-2": "unchanged"}
    assert bench.verdict(status) == "STALE BASELINE: faster: bunnies-5 (faster: re-record with --update-baseline)"
    assert not any(s in bench.FAILING for s in status.values())


def test_a_slowdown_of_15_percent_is_caught_when_the_repeats_agree(current):
    slower = copy.deepcopy(current)
    for case in slower["cases"].values():
        case["time_ratio"] *= 1.15
    quiet = copy.deepcopy(current)
    for case in quiet["cases"].values():
        case["noise"] = 0.01
    assert set(bench.compare(slower, quiet)[1].values()) == {"slower"}


def test_a_change_stands_only_if_every_measurement_shows_it():
    then = {"time_ratio": 1.0, "noise": 0.0}
    assert bench.timing({"time_ratio": 1.3, "attempts": [1.3, 1.2, 1.1]}, then) == "slower"
    assert bench.timing({"time_ratio": 1.3, "attempts": [1.3, 1.01]}, then) == "unchanged"  # one busy moment
    assert bench.timing({"time_ratio": 0.7, "attempts": [0.7, 0.8]}, then) == "faster"
    assert bench.timing({"time_ratio": 1.3, "attempts": [1.3, 0.7]}, then) == "unchanged"  # no side holds


def test_a_case_outside_the_band_is_measured_again(current, device):
    result = copy.deepcopy(current)
    baseline = copy.deepcopy(current)
    baseline["cases"]["mirrors"]["time_ratio"] /= 3  # this run looks 3x slower than the baseline
    bench.confirm(result, baseline, device)
    attempts = {name: case["attempts"] for name, case in result["cases"].items()}
    assert len(attempts["mirrors"]) == 1 + bench.CONFIRM
    assert len(attempts["bunnies-5"]) == len(attempts["teapots-2"]) == 1
    assert all(2.0 < a / baseline["cases"]["mirrors"]["time_ratio"] < 4.5 for a in attempts["mirrors"])
    assert bench.compare(result, baseline)[1]["mirrors"] == "slower"


def test_bench_cli_exit_codes_and_history(tmp_path):
    baseline = json.loads(bench.baseline_path("ci").read_text())
    baseline["cases"]["teapots-2"]["figures"]["ssim"] = 0.5
    path = tmp_path / "altered.json"
    path.write_text(json.dumps(baseline))
    history = tmp_path / "history.jsonl"
    for _ in range(2):
        result = subprocess.run([sys.executable, "-m", "simbench", "bench", "--baseline", str(path), "--repeats", "1",
                                 "--history", str(history)], capture_output=True, text=True)
        assert result.returncode == 1 and "REGRESSION" in result.stdout and "changed: teapots-2" in result.stdout
    lines = [json.loads(line) for line in history.read_text().splitlines()]
    assert len(lines) == 2 and lines[0]["cases"]["teapots-2"]["status"] == "changed"
    assert {"commit", "device", "warp", "date"} <= set(lines[0])
    missing = subprocess.run([sys.executable, "-m", "simbench", "bench", "--baseline", str(tmp_path / "none.json")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "no baseline" in missing.stderr


def test_kernel_tuning_launches_every_variant_on_a_real_frames_buffers(tmp_path):
    """benchmarks/kernel_tuning.py launches each tuned kernel as the renderer does (its arguments
    follow the kernels'), on the CPU at a tiny size: one result per scene, kernel and variant."""
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "kernel_tuning.py"
    out = tmp_path / "tuning.json"
    result = subprocess.run([sys.executable, str(script), "--device", "cpu", "--resolution", "32x18", "--out",
                             str(out)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    results = json.loads(out.read_text())["results"]
    kernels = {(r["scenario"], r["count"], r["kernel"]) for r in results}
    assert len(kernels) == 3 * 3 and all(r["ms"] > 0 for r in results)
    assert {r["kernel"] for r in results} == {"ssr", "direct", "fallback"}


def test_frame_phases_splits_each_frame_at_the_end_of_its_wall_time(tmp_path):
    """benchmarks/frame_phases.py times a frame's calls on the host, overlapped and in turn: on the CPU,
    where every launch runs as it is made, the phases up to the end of the wall time add up to it, and
    the counters' read-back comes after it."""
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "frame_phases.py"
    out = tmp_path / "phases.json"
    result = subprocess.run([sys.executable, str(script), "--device", "cpu", "--cases", "bunnies:2",
                             "--resolution", "16x9", "--frames", "3", "--warmup", "1", "--out", str(out)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    cases = json.loads(out.read_text())["cases"]
    assert [(c["scenario"], c["count"], c["overlap"]) for c in cases] == [("bunnies", 2, True), ("bunnies", 2, False)]
    for case in cases:
        host, figures = case["host_ms"], case["figures_ms"]
        assert all(v >= 0.0 for v in host.values()) and host["read_back"] > 0.0
        if case["overlap"]:  # medians of each phase: their sum is near the median frame, not equal to it
            assert figures["frame"] == pytest.approx(sum(host[k] for k in ("begin", "enqueue", "ahead", "wait")),
                                                     rel=0.5)
        assert host["enqueue"] >= figures["render"]  # the CPU renders as the launches are made
