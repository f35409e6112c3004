"""Tables spread over a Ray cluster, and sweeps: `simbench table --cluster`, `simbench sweep SWEEP.toml`.

Each (count, implementations) row of a table is one Ray task: one GPU per task where the cluster has
GPUs, one CPU (one process) per task otherwise. The driver merges each row into its table as it
arrives and saves the table's files (the same files a serial run writes), so `--resume` picks up
after an interruption in either mode. A task that fails is run once more; a row that fails twice is
reported in one line and the other rows are kept.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

import warp as wp

from simbench.errors import InputError
from simbench.render.bvh.accel import IMPLEMENTATIONS, check_implementation
from simbench.scenario import Overrides, load_scenario, parse_resolution, parse_set, resolve_scenario_path
from simbench.table import TableSpec, add_rows, run_table, start_table, write_outputs

RETRIES = 1  # a failed row is measured once more (a lost worker and an exception alike), then reported


@dataclasses.dataclass(frozen=True)
class Job:
    """One table: what it measures and the folder its files go to."""

    spec: TableSpec
    out: Path


def _device_name(device: str) -> str:
    from simbench.device import init_device

    d = init_device(device)
    return d.name if d.is_cuda else "cpu"


def _measure(spec: TableSpec, count: int, implementations: list[str], device: str) -> list[dict]:
    """A task: one count's rows, measured in the worker on its own device."""
    from simbench.device import init_device
    from simbench.table import measure_row

    return measure_row(spec, count, implementations, init_device(device))


def _connect(cluster: str, device: str | None) -> tuple[dict[str, float], str]:
    """Start (`local`) or join (an address) a Ray runtime; the resources a task asks for and the Warp device
    it runs on (Ray hands each GPU task its own card as cuda:0)."""
    try:
        import ray
    except ModuleNotFoundError:
        raise InputError("--cluster", "", "expected the ray package (pip install 'simbench[cluster]')") from None
    try:
        ray.init(address=None if cluster == "local" else cluster, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR", configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise InputError("--cluster", cluster, f"expected 'local' or a Ray cluster's address ({exc})") from None
    gpus = ray.cluster_resources().get("GPU", 0)
    if device == "cpu" or (device is None and not gpus):
        if device is None:
            print("simbench: no GPU in the Ray cluster: one row per CPU", file=sys.stderr)
        return {"num_cpus": 1}, "cpu"
    if not gpus:
        raise InputError("--device", device, "expected a Ray cluster with GPUs (or --device cpu)")
    return {"num_cpus": 1, "num_gpus": 1}, "cuda:0"


def _reason(exc: Exception) -> str:
    cause = getattr(exc, "cause", None)
    text = str(cause if cause is not None else exc).strip()
    return text.splitlines()[-1] if text else type(exc).__name__


def run_distributed(jobs: list[Job], cluster: str, device: str | None, resume: bool = False) -> list[str]:
    """Every missing row of every job as a Ray task, all submitted at once; returns one line per row that
    failed twice (the others are saved)."""
    import ray

    resources, task_device = _connect(cluster, device)
    try:
        device_name = ray.get(ray.remote(**resources)(_device_name).remote(task_device))
        if task_device == "cpu":  # what a CPU worker cannot build is said once, here
            for job in jobs:
                for impl in job.spec.implementations:
                    check_implementation(impl, wp.get_device("cpu"))
        measure = ray.remote(max_retries=RETRIES, retry_exceptions=True, **resources)(_measure)
        tables, rows = [], []
        for job in jobs:
            table, todo = start_table(job.spec, device_name, job.out, resume)
            tables.append(table)
            rows += [(job, table, count, impls) for count, impls in todo]
        # the largest counts first, so that the last rows to start are short ones and no worker idles long
        rows.sort(key=lambda row: -row[2])
        pending = {measure.remote(job.spec, count, impls, task_device): (job, table, count, impls)
                   for job, table, count, impls in rows}
        failures, total = [], len(pending)
        status = "interrupted"  # unless every row comes back: the rows that did are kept either way
        try:
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                job, table, count, impls = pending.pop(ref)
                try:
                    add_rows(table, ray.get(ref), job.out)
                except ray.exceptions.RayError as exc:
                    failures.append(f"{job.out}: {count} objects ({', '.join(impls)}): failed twice: {_reason(exc)}")
                print(f"simbench: {total - len(pending)}/{total} rows done ({job.out}: {count} objects)",
                      file=sys.stderr)
            status = "complete"
        finally:
            for job, table in zip(jobs, tables):
                table["meta"]["status"] = status
                write_outputs(table, job.out)
        return failures
    finally:
        ray.shutdown()


def run_serial(jobs: list[Job], device: Any, resume: bool = False) -> None:
    for job in jobs:
        run_table(job.spec, device, job.out, resume)


SWEEP_KEYS = {"scenarios", "counts", "resolutions", "implementations", "frames", "warmup", "reference_every", "seed",
              "set"}


def load_sweep(path: Path, out: Path) -> list[Job]:
    """A sweep file: the grid scenarios x resolutions (one table each, in OUT/SCENARIO_WxH) x counts x
    implementations. `counts` is a list, or a table of lists keyed by scenario."""
    src = str(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(src, "", f"cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(src, "", f"malformed TOML ({exc})") from None
    for key in raw:
        if key not in SWEEP_KEYS:
            raise InputError(src, key, f"unknown key (expected some of: {', '.join(sorted(SWEEP_KEYS))})")

    def strings(key: str, default: list[str] | None = None) -> list[str]:
        value = raw.get(key, default)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise InputError(src, key, f"expected a non-empty list of strings, got {value!r}")
        return value

    def integer(key: str, default: int, low: int) -> int:
        value = raw.get(key, default)
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise InputError(src, key, f"expected an integer >= {low}, got {value!r}")
        return value

    def count_list(key: str, value: Any) -> list[int]:
        ok = isinstance(value, list) and value and all(isinstance(c, int) and not isinstance(c, bool) and c >= 0
                                                        for c in value)
        if not ok:
            raise InputError(src, key, f"expected a non-empty list of object counts (integers >= 0), got {value!r}")
        return value

    scenarios = strings("scenarios")
    for name in scenarios:
        try:
            resolve_scenario_path(name)
        except InputError as exc:
            raise InputError(src, "scenarios", f"{name!r}: {exc.expected}") from None
    counts = raw.get("counts")
    if isinstance(counts, dict):
        for name in counts:
            if name not in scenarios:
                raise InputError(src, f"counts.{name}", f"expected one of the scenarios ({', '.join(scenarios)})")
        per_scenario = {s: count_list(f"counts.{s}", counts.get(s)) for s in scenarios}
    else:
        per_scenario = {s: count_list("counts", counts) for s in scenarios}
    resolutions = []
    for text in strings("resolutions"):
        try:
            resolutions.append(parse_resolution(text))
        except ValueError as exc:
            raise InputError(src, "resolutions", str(exc)) from None
    implementations = strings("implementations", ["simbench", "rebuild", "wp.Mesh"])
    for impl in implementations:
        if impl not in IMPLEMENTATIONS:
            raise InputError(src, "implementations",
                             f"unknown {impl!r} (expected some of: {', '.join(IMPLEMENTATIONS)})")
    sets = raw.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(v, str) for v in sets):
        raise InputError(src, "set", f"expected a list of \"KEY.PATH=VALUE\" strings, got {sets!r}")
    for text in sets:
        try:
            parse_set(text)
        except InputError as exc:
            raise InputError(src, "set", f"{text!r}: {exc.expected}") from None
    seed = raw.get("seed")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
        raise InputError(src, "seed", f"expected an integer, got {seed!r}")
    frames, warmup = integer("frames", 300, 1), integer("warmup", 10, 0)
    reference_every = integer("reference_every", 50, 0)
    jobs = []
    for scenario in scenarios:
        for w, h in resolutions:
            overrides = Overrides(resolution=(w, h), seed=seed, sets=tuple(sets))
            load_scenario(scenario, overrides)  # every table's scenario checked before anything runs
            spec = TableSpec(scenario, overrides, per_scenario[scenario], implementations, frames, warmup,
                             reference_every)
            jobs.append(Job(spec, out / f"{Path(scenario).stem}_{w}x{h}"))
    return jobs
