"""Scenario keys for tests, as `--set KEY=VALUE` overrides (what a user would type), not edited TOML."""

import json

from simbench.scenario import Overrides


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return json.dumps(value)


def overrides(keys: dict | None = None, **kw) -> Overrides:
    """Overrides(**kw) plus `--set` for each KEY.PATH: value of `keys`."""
    return Overrides(**kw, sets=tuple(f"{k}={toml_value(v)}" for k, v in (keys or {}).items()))
