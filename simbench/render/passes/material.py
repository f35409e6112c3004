"""Materials as kernels see them: a table indexed by a triangle's material id."""

from __future__ import annotations

import warp as wp

from simbench.scene import Materials

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.struct
class MaterialTable:
    albedo: wp.array(dtype=wp.vec3)
    checker_albedo: wp.array(dtype=wp.vec3)  # equal to albedo where the material has no checker
    checker_size: wp.array(dtype=wp.float32)
    reflectivity: wp.array(dtype=wp.float32)


def material_table(materials: Materials) -> MaterialTable:
    table = MaterialTable()
    table.albedo = materials.albedo
    table.checker_albedo = materials.checker_albedo
    table.checker_size = materials.checker_size
    table.reflectivity = materials.reflectivity
    return table


@wp.func
def on_albedo_square(checker_size: float, p: wp.vec3) -> bool:
    """Whether world point p lies on a square of the albedo (else of the checker albedo): a checkerboard
    in world X-Y with squares of checker_size."""
    cell = int(wp.floor(p[0] / checker_size)) + int(wp.floor(p[1] / checker_size))
    return cell % 2 == 0


@wp.func
def albedo_at(table: MaterialTable, material: int, p: wp.vec3) -> wp.vec3:
    """Material `material`'s albedo at world point p."""
    if on_albedo_square(table.checker_size[material], p):
        return table.albedo[material]
    return table.checker_albedo[material]
