"""Bad input ends in one line naming the file or option and what was expected, exit 2, no traceback;
a stopped run keeps what it computed and says so. The commands run in this process (`cli.main`),
except where a signal must reach a process of its own."""

import errno
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simbench import cli
from simbench.errors import InputError
from simbench.files import write_atomic, write_json


@pytest.fixture(autouse=True)
def _keep_signal_handlers():
    """`cli.main` installs its handlers of Ctrl-C, SIGTERM and SIGHUP: put pytest's back afterwards."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def _main(capsys, *argv: str) -> tuple[int, list[str]]:
    """Exit code and stderr lines of `simbench ARGV` run here (argparse's SystemExit included)."""
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    return code, capsys.readouterr().err.strip().splitlines()


def _files(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "a_file").write_text("")
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "metrics.json").write_text('{"frames": ')
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "metrics.json").write_text('{"frames": 5}')
    (tmp_path / "baseline.json").write_text(json.dumps(
        {"suite": "ci", "device": "cpu", "calibration_ms": 1.0, "cases": {"bunnies-5": {}}}))
    (tmp_path / "sweep.toml").write_text('scenarios = ["bunnies"]\nresolutions = ["16x9"]\ncounts = [1]\n'
                                         'implementations = ["simbench", "nope"]\nframes = 1\n')
    return {"file": tmp_path / "a_file", "cut": cut, "foreign": foreign, "baseline": tmp_path / "baseline.json",
            "sweep": tmp_path / "sweep.toml"}


TINY = ("--resolution", "16x9", "--device", "cpu")

# (argv with {placeholders} from _files and {out}, what the one line must say)
BAD_INPUTS = [
    (("table", "bunnies", "--counts", "1", "--frames", "1", *TINY, "--out", "{file}"),
     "{file}: --out: expected a folder that can be written"),
    (("table", "bunnies", "--counts", "1", "--frames", "1", *TINY, "--out", "/proc/simbench_test"),
     "/proc/simbench_test: --out: expected a folder that can be written"),
    (("report", "{cut}"), "{cut}/metrics.json: expected a JSON file written by simbench"),
    (("report", "{foreign}"), "{foreign}/metrics.json: frames: expected list, got int"),
    (("bench", "--baseline", "{baseline}"), "{baseline}: cases.bunnies-5.figures: expected a table"),
    (("run", "bunnies", "--resolution", "16384x16384", "--frames", "1", "--device", "cpu", "--out", "{out}"),
     "--resolution: render.resolution: expected a frame whose buffers fit"),
    (("scene", "bunnies", "--device", "cpu", "--set", "physics.rigid.backend=foo"),
     "--set physics.rigid.backend=foo: physics.rigid.backend: expected one of 'auto', 'mujoco', 'mujoco_warp'"),
    (("scene", "bunnies", "--device", "cpu", "--count", "-2"), "--count: dynamic.count: expected an integer"),
    (("sweep", "{sweep}", "--out", "{out}", "--device", "cpu"), "{sweep}: implementations: unknown 'nope'"),
]


@pytest.mark.parametrize(("argv", "says"), BAD_INPUTS, ids=[" ".join(a[:2]) + f" #{k}"
                                                          for k, (a, _) in enumerate(BAD_INPUTS)])
def test_bad_input_is_one_line_naming_its_source_and_exit_2(tmp_path, capsys, argv, says):
    names = {k: str(v) for k, v in _files(tmp_path).items()} | {"out": str(tmp_path / "out")}
    code, err = _main(capsys, *(a.format(**names) for a in argv))
    assert code == 2
    assert len(err) == 1 and err[0].startswith("simbench: error: " + says.format(**names)), err


def test_a_write_that_fails_keeps_the_file_before_it_and_names_it(tmp_path):
    """A full disk mid-write: the file as it was, no temporary file left, one error naming it."""
    path = tmp_path / "metrics.json"
    write_json(path, {"frames": [1]})

    def fills_the_disk(tmp: Path) -> None:
        tmp.write_text('{"frames": [1, 2')
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(InputError, match=r"metrics\.json: could not be written \(No space left on device\)"):
        write_atomic(path, fills_the_disk)
    assert json.loads(path.read_text()) == {"frames": [1]}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_cuda_without_a_gpu_is_one_line(capsys):
    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("this machine has a GPU")
    code, err = _main(capsys, "scene", "bunnies", "--device", "cuda")
    assert code == 2 and err == ["simbench: error: --device: expected one of: cpu (no CUDA device is available "
                                 "here), got 'cuda'"]


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_run_stopped_by_a_signal_keeps_its_frames_and_says_interrupted(tmp_path, sig, code):
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "simbench", "run", "bunnies", "--count", "1", *TINY,
                            "--frames", "100000", "--out", str(out)], stderr=subprocess.PIPE, text=True)
    metrics = out / "metrics.json"
    deadline = time.monotonic() + 300
    while not (metrics.exists() and json.loads(metrics.read_text())["frames"]):
        assert run.poll() is None and time.monotonic() < deadline, "the run ended before its first frame"
        time.sleep(0.2)
    os.kill(run.pid, sig)
    _, err = run.communicate(timeout=120)
    report = json.loads(metrics.read_text())
    assert run.returncode == code and "Traceback" not in err, (run.returncode, err[-2000:])
    assert err.strip().splitlines()[-1].startswith(f"simbench: interrupted ({sig.name}"), err[-2000:]
    assert report["status"] == "interrupted" and len(report["frames"]) >= 1
    assert len(list((out / "frames").glob("frame_*.png"))) >= len(report["frames"])


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the finalizer's, as it should
def test_a_stop_whose_exception_a_finalizer_swallowed_still_stops_the_run_at_the_next_frame(device, tmp_path):
    """A stopping signal can land while Python runs an object's finalizer, whose exceptions it reports
    and ignores: the run still stops, before its next frame, with the frames it drew kept."""
    from simbench import files
    from simbench.runner import run
    from simbench.scenario import Overrides, load_scenario
    from simbench.scene import build_scene
    from simbench.simulation import Simulation

    class SignalledWhileFinalized:
        def __del__(self):
            files.stop_on_signal(signal.SIGTERM, None)

    def before_frame(sim):
        frames_begun.append(1)
        if len(frames_begun) == 2:
            SignalledWhileFinalized()  # dropped at once: its finalizer's Stopped is ignored

    frames_begun = []
    scene = build_scene(load_scenario("bunnies", Overrides(count=1, resolution=(32, 18))), device)
    try:
        with pytest.raises(files.Stopped):
            run(Simulation(scene), 10, tmp_path / "run", before_frame=before_frame)
    finally:
        files.forget_signals()
    report = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert report["status"] == "interrupted" and len(report["frames"]) == 2 and len(frames_begun) == 2


def test_a_table_stopped_by_sigterm_keeps_its_rows_and_says_interrupted(tmp_path):
    out = tmp_path / "table"
    table = subprocess.Popen([sys.executable, "-m", "simbench", "table", "bunnies", "--counts", "1,2,3,4,5,6,7,8",
                              "--frames", "100", "--warmup", "0", "--reference-every", "0", "--implementations",
                              "simbench", *TINY, "--out", str(out)], stderr=subprocess.PIPE, text=True)
    saved = out / "table.json"
    deadline = time.monotonic() + 300
    while not (saved.exists() and json.loads(saved.read_text())["rows"]):
        assert table.poll() is None and time.monotonic() < deadline, "the table ended before its first row"
        time.sleep(0.2)
    os.kill(table.pid, signal.SIGTERM)
    _, err = table.communicate(timeout=120)
    kept = json.loads(saved.read_text())
    assert table.returncode == 143 and "Traceback" not in err
    assert kept["meta"]["status"] == "interrupted" and 1 <= len(kept["rows"]) < 8
    assert (out / "table.md").read_text().count("| simbench |") == len(kept["rows"])


# The fuzz test's words: every subcommand with values good and bad, at sizes a CPU runs in a moment.
_VALUES = {
    "--count": ["1", "0", "-2", "x"], "--counts": ["1", "1,2", "0", "a,b", ""], "--frames": ["1", "0", "-1", "z"],
    "--resolution": ["16x9", "8x8", "0x9", "16x", "big", "16384x16384"], "--seed": ["0", "7", "-1", "s"],
    "--device": ["cpu", "gpu", "cuda:9"], "--warmup": ["0", "-1"], "--reference-every": ["0", "1", "-3"],
    "--set": ["physics.rigid.iterations=5", "physics.rigid.iterations=-1", "render.max_bounces=1", "nope=1",
              "render.shadow=hybrid", "render.shadow=fog", "physics.rigid.backend=mujoco_warp", "frames"],
    "--implementations": ["simbench", "simbench,rebuild", "nope", ""], "--segments": ["1", "0", "65"],
    "--repeats": ["0", "-1", "x"], "--shadow": ["map", "map,raytrace", "fog"],
}
_SCENARIOS = ["bunnies", "teapots", "mirrors", "nope", "{file}", "{sweep}"]
_COMMANDS = {  # subcommand: (options it takes, options always given so that a good run stays small)
    "scene": (["--count", "--seed", "--device", "--set", "--resolution"], []),
    "render": (["--count", "--seed", "--device", "--set", "--resolution", "--shadow"],
               ["--resolution", "16x9", "--device", "cpu", "--out", "{out}"]),
    "run": (["--count", "--seed", "--device", "--set", "--frames", "--reference-every"],
            ["--resolution", "16x9", "--frames", "1", "--device", "cpu", "--out", "{out}"]),
    "table": (["--counts", "--frames", "--warmup", "--seed", "--device", "--implementations", "--reference-every",
               "--set"], ["--counts", "1", "--frames", "1", "--resolution", "16x9", "--device", "cpu",
                          "--out", "{out}"]),
    "report": ([], []), "sweep": (["--device"], ["--out", "{out}", "--device", "cpu"]),
    "bench": (["--repeats", "--device"], ["--baseline", "{baseline}"]), "assets": (["--segments"], []),
}


@st.composite
def _argv(draw) -> list[str]:
    command = draw(st.sampled_from(sorted(_COMMANDS)))
    options, fixed = _COMMANDS[command]
    argv = [command]
    if command in ("scene", "render", "run", "table"):
        argv.append(draw(st.sampled_from(_SCENARIOS)))
    elif command == "report":
        argv.append(draw(st.sampled_from(["{cut}", "{foreign}", "{out}", "{file}"])))
    elif command == "sweep":
        argv.append(draw(st.sampled_from(["{sweep}", "{file}", "{baseline}", "missing.toml"])))
    argv += fixed  # given first: a drawn option after it overrides it, as on the command line
    for option in draw(st.lists(st.sampled_from(options), max_size=3, unique=True)) if options else []:
        argv += [option, draw(st.sampled_from(_VALUES[option]))]
    return argv


@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=_argv())
def test_no_command_line_ends_in_a_traceback(tmp_path, capsys, argv):
    """Whatever the words, a command ends with exit 0, or one line and exit 2 (bad input) or 3 (a
    simulation that stopped); an exception escaping `main` fails this test with its traceback."""
    work = Path(tempfile.mkdtemp(dir=tmp_path))  # tmp_path is one folder for every example
    names = {k: str(v) for k, v in _files(work).items()} | {"out": str(work / "out")}
    argv = [a.format(**names) for a in argv]
    code, err = _main(capsys, *argv)
    assert code in (0, 2, 3), (argv, code, err)
    assert not any("Traceback" in line for line in err), (argv, err)
    if code != 0:  # the error is the last line (a run says first how long its kernels took to load)
        assert err and re.match(r"simbench( \w+)?: (error|simulation stopped): ", err[-1]), (argv, err)


@pytest.mark.parametrize("script, argv, says", [
    ("kernel_registers.py", ["--modules", "passes.nosuch"], "--modules: passes.nosuch: expected a module"),
    ("kernel_registers.py", ["--modules", "passes.shadows"], "expected a module that defines kernels"),
    ("ab_trees.py", ["no-such-revision"], "REV: no-such-revision: expected a git revision"),
    ("render.py", ["--device", "cpu", "--cases", "", "--timing-cases", "nosuch:5", "--out", "never.json"],
     "nosuch: no such scenario"),
    ("render.py", ["--timing-cases", "bunnies:x", "--out", "never.json"], "--timing-cases: expected SCENARIO:COUNT"),
])
def test_a_benchmark_script_given_bad_input_says_so_in_one_line(script, argv, says):
    root = Path(__file__).resolve().parent.parent
    run = subprocess.run([sys.executable, str(root / "benchmarks" / script), *argv], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "CUDA_VISIBLE_DEVICES": ""})
    lines = [line for line in run.stderr.splitlines() if not line.startswith("Warp CUDA warning")]
    assert run.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"{script}: error: ")
    assert says in lines[0] and "Traceback" not in run.stderr
