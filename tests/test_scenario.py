import copy
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simbench.errors import InputError
from simbench.scenario import SCENARIO_DIR, Overrides, load_scenario, scenario_from_dict, tomllib

SCENARIOS = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simbench", *args], capture_output=True, text=True)


def _raw(name: str) -> dict:
    return tomllib.loads((SCENARIO_DIR / f"{name}.toml").read_text())


def test_the_four_scenarios_of_the_paper_exist_and_load():
    assert set(SCENARIOS) >= {"bunnies", "teapots", "reflective_bunnies", "mirrors"}
    for name in SCENARIOS:
        s = load_scenario(name)
        assert s.name == name and s.dynamic.count > 0 and s.lights


def test_overrides_replace_the_files_values():
    s = load_scenario("bunnies", Overrides(count=3, resolution=(160, 90), frames=4, seed=9))
    assert (s.dynamic.count, s.render.resolution, s.frames, s.dynamic.seed) == (3, (160, 90), 4, 9)
    assert load_scenario(str(SCENARIO_DIR / "bunnies.toml")).dynamic.count == _raw("bunnies")["dynamic"]["count"]


@pytest.mark.parametrize(
    ("edit", "key", "phrase"),
    [
        (lambda d: d["render"].update(max_bouncs=2), "render.max_bouncs", "unknown key"),
        (lambda d: d["render"].update(resolution=[1280, "720"]), "render.resolution", "expected an integer"),
        (lambda d: d["render"].update(resolution=[1280]), "render.resolution", "array of 2 integers"),
        (lambda d: d["render"].update(shadow="soft"), "render.shadow", "'map', 'raytrace'"),
        (lambda d: d["physics"].update(rigid={"solver": "lcp"}), "physics.rigid.solver", "'auto', 'newton', 'cg'"),
        (lambda d: d["materials"]["floor"].update(reflectivity=1.5), "materials.floor.reflectivity", "in [0, 1]"),
        (lambda d: d["camera"].update(fov=True), "camera.fov", "a finite number"),
        (lambda d: d["camera"].pop("position"), "camera.position", "missing"),
        (lambda d: d["static"][1].update(material="gold"), "static[1].material", "unknown material 'gold'"),
        (lambda d: d["dynamic"].update(count=-3), "dynamic.count", "in [0, 1000000]"),
        (lambda d: d.update(lights=[]), "lights", "at least one light"),
        (lambda d: d["dynamic"].update(spawn_max=[0, 0, -5]), "dynamic.spawn_max", "spawn_min"),
    ],
)
def test_bad_values_name_file_key_and_expectation(tmp_path, edit, key, phrase):
    raw = _raw("bunnies")
    edit(raw)
    with pytest.raises(InputError) as err:
        scenario_from_dict(raw, "bunnies.toml")
    assert err.value.key == key
    assert phrase in str(err.value)
    assert str(err.value).startswith(f"bunnies.toml: {key}: ")


@pytest.mark.parametrize(
    ("content", "phrase"),
    [
        ("name = 'x'\n[camera\n", "malformed TOML"),
        ("name = 'x'\n", "camera: missing"),
        (None, "no such scenario file"),
    ],
)
def test_cli_bad_file_gives_one_line_and_exit_2(tmp_path, content, phrase):
    path = tmp_path / "s.toml"
    if content is not None:
        path.write_text(content)
    result = _cli("scene", str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert str(path) in lines[0] and phrase in lines[0]


def test_cli_bad_options_give_one_line_and_exit_2():
    for args in (["scene", "nosuch"], ["scene", "bunnies", "--resolution", "12"], ["scene", "bunnies", "--count", "x"]):
        result = _cli(*args)
        assert result.returncode == 2, args
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr


_scalars = st.one_of(
    st.integers(-10**7, 10**7), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.text(max_size=8), st.lists(st.integers(-5, 5), max_size=4), st.dictionaries(st.text(max_size=4), st.integers()),
)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _unknown_keys(node, free_names=False) -> bool:
    """Whether an added `zz_` key is left anywhere but among the material names (which are free)."""
    if isinstance(node, list):
        return any(_unknown_keys(v) for v in node)
    if not isinstance(node, dict):
        return False
    if not free_names and any(str(k).startswith("zz_") for k in node):
        return True
    return any(_unknown_keys(v, free_names=k == "materials") for k, v in node.items())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), name=st.sampled_from(SCENARIOS))
def test_random_edits_never_raise_anything_but_input_error(data, name):
    raw = copy.deepcopy(_raw(name))
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(raw) if p]
        path = data.draw(st.sampled_from(paths))
        parent = raw
        for k in path[:-1]:
            parent = parent[k]
        action = data.draw(st.sampled_from(["replace", "delete", "add"]))
        if action == "delete" and isinstance(parent, dict):
            del parent[path[-1]]
        elif action == "add" and isinstance(parent, dict):
            parent["zz_" + data.draw(st.text(max_size=6))] = data.draw(_scalars)  # never a key of the schema
        else:
            parent[path[-1]] = data.draw(_scalars)
    try:
        scenario_from_dict(raw, f"{name}.toml")
    except InputError as exc:
        assert str(exc).startswith(f"{name}.toml: ")
        assert "\n" not in str(exc)
    else:
        assert not _unknown_keys(raw), "a key the schema does not have was accepted"


def test_random_edit_through_the_cli_has_no_traceback(tmp_path):
    text = (SCENARIO_DIR / "bunnies.toml").read_text().replace("max_steps = 2048", "max_steps = 'many'")
    path = Path(tmp_path / "edited.toml")
    path.write_text(text)
    result = _cli("scene", str(path))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "render.ssr.max_steps: expected an integer" in result.stderr


def test_docs_list_every_scenario_key_and_results_tables_match_their_files():
    """docs/scenarios.md is generated from the schema and the README's tables from benchmarks/results/:
    `results_tables.py --check` fails when either is stale; every key path of the schema is in the page."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    result = subprocess.run([sys.executable, str(root / "benchmarks" / "results_tables.py"), "--check"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    page = (root / "docs" / "scenarios.md").read_text()
    for key in ("physics.rigid.backend", "physics.deformable.solver", "render.ssr.resolve_sky", "lights[].kind",
                "materials.NAME.reflectivity", "static[].arc", "dynamic.count"):
        assert f"| `{key}` |" in page
