import copy
import json
import subprocess
import sys

from simbench import bench


def test_bench_passes_on_an_unchanged_tree_and_fails_on_an_altered_figure(device, tmp_path):
    current = bench.run_suite("ci", device)
    baseline = json.loads(bench.baseline_path("ci").read_text())
    lines, regressed = bench.compare(current, baseline, threshold=1.0)  # loose on time: this is a test
    assert not regressed, "\n".join(lines)
    altered = copy.deepcopy(baseline)
    altered["cases"]["bunnies-5"]["figures"]["raytraced_pixels"] += 1
    lines, regressed = bench.compare(current, altered, threshold=1.0)
    assert regressed and any("CHANGED" in line for line in lines)
    slower = copy.deepcopy(baseline)
    slower["cases"]["mirrors"]["time_ratio"] = current["cases"]["mirrors"]["time_ratio"] / 3
    assert bench.compare(current, slower, threshold=0.25)[1]


def test_bench_cli_exit_codes(tmp_path):
    baseline = json.loads(bench.baseline_path("ci").read_text())
    baseline["cases"]["teapots-2"]["figures"]["ssim"] = 0.5
    path = tmp_path / "altered.json"
    path.write_text(json.dumps(baseline))
    result = subprocess.run([sys.executable, "-m", "simbench", "bench", "--baseline", str(path), "--threshold", "5"],
                            capture_output=True, text=True)
    assert result.returncode == 1 and "REGRESSION" in result.stdout
    missing = subprocess.run([sys.executable, "-m", "simbench", "bench", "--baseline", str(tmp_path / "none.json")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "no baseline" in missing.stderr
