"""The published figures simbench reproduces, kept as data.

D. V. Macedo and M. A. F. Rodrigues, hybrid rendering combining Screen Space Reflection with GPU ray
tracing (VTracer): Table I (rigid Stanford bunnies) and Table II (deformable Utah teapots). Each row:
objects, triangles (x10^3), dynamic triangles (x10^3), frame time mean, std, min, max (ms).
"""

from __future__ import annotations

CITATION = ("D. V. Macedo, M. A. F. Rodrigues: a hybrid rendering methodology combining Screen Space "
            "Reflection with GPU ray tracing at interactive rates (VTracer), Tables I and II")

_COLUMNS = ("objects", "triangles_k", "dynamic_k", "mean_ms", "std_ms", "min_ms", "max_ms")

TABLE_I = {  # rigid bunnies
    "CUDA": [(5, 3.2, 2.5, 15.2, 0.7, 14.0, 17.7), (10, 5.7, 5.0, 18.4, 1.1, 16.1, 21.5),
             (15, 8.2, 7.5, 22.6, 1.2, 21.0, 26.5), (20, 10.7, 10.0, 28.9, 1.4, 25.5, 32.4),
             (25, 13.2, 12.5, 31.7, 1.6, 29.6, 37.7), (30, 15.7, 15.0, 36.5, 1.5, 34.4, 43.7)],
    "OptiX": [(5, 3.2, 2.5, 39.1, 2.1, 36.2, 46.5), (10, 5.7, 5.0, 55.1, 2.6, 52.7, 63.5),
              (15, 8.2, 7.5, 75.7, 3.7, 70.6, 94.0), (20, 10.7, 10.0, 98.6, 3.7, 88.2, 113.3),
              (25, 13.2, 12.5, 111.1, 5.3, 104.0, 135.3), (30, 15.7, 15.0, 129.3, 6.8, 122.1, 163.9)],
}
TABLE_II = {  # deformable teapots; CUDA at 5 objects: min and max 13.6, 13.6 as printed (below its mean)
    "CUDA": [(5, 3.0, 2.8, 14.7, 0.8, 13.6, 13.6), (10, 5.9, 5.7, 21.9, 1.2, 20.5, 26.5),
             (15, 8.8, 8.6, 28.4, 1.1, 26.5, 31.1), (20, 11.6, 11.4, 36.4, 1.5, 33.8, 41.5),
             (25, 14.5, 14.3, 44.3, 2.0, 40.6, 51.7), (30, 17.4, 17.2, 50.0, 1.9, 45.4, 55.1)],
    "OptiX": [(5, 3.0, 2.8, 40.9, 0.7, 39.8, 43.5), (10, 5.9, 5.7, 59.5, 2.7, 56.0, 66.3),
              (15, 8.8, 8.6, 80.7, 2.9, 76.0, 88.2), (20, 11.6, 11.4, 103.3, 3.9, 95.9, 115.0),
              (25, 14.5, 14.3, 117.0, 4.4, 113.0, 136.6), (30, 17.4, 17.2, 138.7, 6.5, 132.9, 159.1)],
}


TITLES = {"table1": "Table I (rigid Stanford bunnies)", "table2": "Table II (deformable Utah teapots)"}
_TABLES = {"table1": TABLE_I, "table2": TABLE_II}
NAMES = ("none", *_TABLES)  # a scenario's `paper` key: the published table it reproduces, if any


def paper_table(name: str) -> dict[str, list[dict]]:
    """The rows of the paper's table `name` (table1, table2; none: no rows) per implementation, as dicts."""
    return {impl: [dict(zip(_COLUMNS, row)) for row in rows] for impl, rows in _TABLES.get(name, {}).items()}


def paper_row(name: str, implementation: str, objects: int) -> dict | None:
    return next((r for r in paper_table(name).get(implementation, []) if r["objects"] == objects), None)
