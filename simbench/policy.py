"""The numbers behind every `auto` default, in one place, each chosen by a measurement. Code reads
them from here; the scenario keys' comments (docs/scenarios.md) and the table in docs/physics.md are
filled in from here by benchmarks/results_tables.py, never typed by hand."""

from __future__ import annotations

AUTO_WARP_BODIES = 200
AUTO_NEWTON_BODIES = 100
AUTO_POOL_BODIES = 100
AUTO_SLEEP_BODIES = 100

VALUES = {name: value for name, value in globals().items() if name.startswith("AUTO_")}

# key: (its number, what `auto` does with it, why), as docs/physics.md shows them
RULES = {
    "physics.rigid.backend": (
        AUTO_WARP_BODIES, "MJWarp on a CUDA device from this many bodies, MuJoCo C below and on the CPU",
        "MJWarp steps one world of a few bodies slower than MuJoCo C (its launches dominate) and a pile of "
        "hundreds faster (benchmarks/physics_backends.py)"),
    "physics.rigid.solver": (
        AUTO_NEWTON_BODIES, "Newton up to this many free bodies, CG past them (Newton for MJWarp's sleeping; CG "
        "for MJWarp on a GPU above 5 bodies, where its Newton cannot launch)",
        "Newton factorizes each island's constraint Hessian, which fills in once hundreds of bodies pile up "
        "(benchmarks/rigid_solvers.py)"),
    "physics.rigid.threads": (
        AUTO_POOL_BODIES, "MuJoCo C on its thread pool (cores - 1) from this many bodies, on one thread below",
        "the pool loses at 30 bunnies and wins at 300 (benchmarks/physics_backends.py)"),
    "physics.rigid.sleep": (
        AUTO_SLEEP_BODIES, "MuJoCo C's sleeping islands on up to this many bodies; never MJWarp's",
        "sleeping saves MuJoCo C's frame up to 100 bunnies and not at 300; MJWarp's cost more than it saved "
        "at 30 (benchmarks/README.md)"),
}
