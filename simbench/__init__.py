"""simbench: physics drives a hybrid SSR + ray-traced renderer; measure speed and image quality.

Pipeline, one module per stage, data flowing one way:
scenario (TOML) -> scene (meshes, lists, device buffers) -> physics state -> vertex buffers -> BVH
-> render passes -> images and metrics.

Coordinates everywhere: right-handed, Z up, metres (MuJoCo's convention and the teapot data's).
"""

__version__ = "0.1.0"
