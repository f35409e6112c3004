"""The fixed frames that refactors must leave bit-identical (tests/test_golden_frames.py)."""

import numpy as np

from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene
from simbench.simulation import Simulation

CASES = {"bunnies": 4, "teapots": 3, "mirrors": 4}  # scenario: objects
FRAMES = 3  # simulated before the image is taken: physics, vertices, refit and every pass ran
RESOLUTION = (48, 27)


def frames(device) -> dict[str, np.ndarray]:
    out = {}
    for name, count in CASES.items():
        scene = build_scene(load_scenario(name, Overrides(count=count, resolution=RESOLUTION, seed=1)), device)
        sim = Simulation(scene)
        for _ in range(FRAMES):
            sim.step()
        out[name] = sim.renderer.to_numpy(sim.renderer.image).astype(np.float32)
        out[f"{name}_reference"] = sim.renderer.to_numpy(sim.renderer.render_reference()).astype(np.float32)
        sim.close()
    return out
