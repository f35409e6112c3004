"""`simbench report DIR`: one self-contained HTML page for a `run`, `render` or `table` folder.

Everything is inline (images as data URIs, plots drawn here with matplotlib), so the file opens in a
browser from anywhere, no server needed:
- a run: its frames as an animation (an animated GIF of up to MAX_FRAMES evenly spaced frames), the
  ray distribution of the frames that had a reference, the time of each stage per frame as a stacked
  plot, SSIM and RMSE over frames, and its summary;
- a render: hybrid, reference, SSR alone and the ray distribution side by side, the G-buffer views,
  the pass times and the quality figures;
- a table: the table and its plot.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from simbench.errors import InputError
from simbench.files import write_atomic

MAX_FRAMES = 120  # frames in a run's animation: enough to see it move, small enough to stay one file
MAX_RAYDIST = 12  # ray-distribution images in a run's report, evenly spaced where it has more
STAGES = ["physics", "vertices", "refit", "raster", "shadow_map", "direct", "ssr", "raytrace", "compose"]


def _png_uri(data: bytes, kind: str = "png") -> str:
    return f"data:image/{kind};base64," + base64.b64encode(data).decode("ascii")


def _image(path: Path, caption: str) -> str:
    return _image_bytes(path.read_bytes(), caption)


def _plot(draw, title: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=100)
    draw(ax)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return _image_bytes(buf.getvalue(), title)


def _image_bytes(data: bytes, caption: str, kind: str = "png") -> str:
    return (f'<figure><img src="{_png_uri(data, kind)}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _animation(frames: list[Path]) -> str:
    import imageio.v3 as iio

    picked = [frames[i] for i in np.linspace(0, len(frames) - 1, min(len(frames), MAX_FRAMES)).astype(int)]
    images = np.stack([iio.imread(p)[..., :3] for p in picked])
    gif = iio.imwrite("<bytes>", images, extension=".gif", duration=1000 / 30, loop=0)
    return _image_bytes(gif, f"{len(picked)} of {len(frames)} frames", kind="gif")


def _summary_table(rows: list[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _markdown_table(text: str) -> str:
    """The first Markdown table of `text` as an HTML table."""
    lines = [line for line in text.splitlines() if line.startswith("|")]
    if len(lines) < 2:
        return ""
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cells[0])
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in cells[2:])
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _run_sections(folder: Path, metrics: dict) -> list[str]:
    frames = sorted((folder / "frames").glob("frame_*.png"))
    records = metrics["frames"]
    parts = []
    if frames:
        parts.append("<h2>Frames</h2>" + _animation(frames))
    raydist = sorted((folder / "raydist").glob("frame_*.png"))
    if raydist:
        shown = [raydist[i] for i in np.linspace(0, len(raydist) - 1, min(len(raydist), MAX_RAYDIST)).astype(int)]
        which = "every frame that had a reference" if len(shown) == len(raydist) else (
            f"{len(shown)} of the {len(raydist)} frames that had a reference, evenly spaced")
        parts.append(f"<h2>Who made each reflection</h2><p>pink: ray tracing; blue: SSR; {which}</p><div class=row>"
                     + "".join(_image(p, p.stem) for p in shown) + "</div>")
    if records:
        stages = [s for s in STAGES if s in records[0]["ms"]]

        def stacked(ax):
            x = [r["frame"] for r in records]
            ax.stackplot(x, *[[r["ms"].get(s, 0.0) for r in records] for s in stages], labels=stages)
            # with the physics overlapped, the frame takes less than its stages' sum
            ax.plot(x, [r["ms"]["frame"] for r in records], color="black", linewidth=1, label="whole frame")
            ax.set_xlabel("frame")
            ax.set_ylabel("ms")
            ax.legend(fontsize=7, ncol=3, loc="upper right")

        parts.append("<h2>Time per frame, stage by stage</h2>" + _plot(stacked, "time of each stage (ms)"))
        quality = [r for r in records if "ssim" in r]
        if quality:
            def curves(ax):  # each metric on its own axis: SSIM near 1, RMSE near 0
                x = [r["frame"] for r in quality]
                ax.plot(x, [r["ssim"] for r in quality], marker="o", color="tab:blue")
                ax.set_ylabel("SSIM", color="tab:blue")
                ax.set_xlabel("frame")
                other = ax.twinx()
                other.plot(x, [r["rmse"] for r in quality], marker="s", color="tab:red")
                other.set_ylabel("RMSE", color="tab:red")

            parts.append("<h2>Quality against the reference</h2>" + _plot(curves, "SSIM (left) and RMSE (right)"))
    summary = metrics.get("summary", {})
    rows = [("scenario", str(metrics.get("scenario"))), ("objects", str(metrics.get("count"))),
            ("physics", str(metrics.get("physics"))), ("device", str(metrics.get("device"))),
            ("resolution", "x".join(str(v) for v in metrics.get("resolution", []))),
            ("frames", str(len(records))), ("status", str(metrics.get("status")))]
    rows += [(f"{k} (ms)", f"{v['mean']:.3f} ± {v['std']:.3f}") for k, v in summary.items() if k.endswith("_ms")]
    if "ssim" in summary:
        rows += [("SSIM mean / min", f"{summary['ssim']['mean']:.4f} / {summary['ssim']['min']:.4f}"),
                 ("RMSE mean / max", f"{summary['rmse']['mean']:.4f} / {summary['rmse']['max']:.4f}")]
    return [*parts, "<h2>Summary</h2>" + _summary_table(rows)]


def _render_sections(folder: Path, report: dict) -> list[str]:
    main = [("hybrid", "hybrid"), ("reference", "ray-traced reference"), ("ssr_only", "SSR alone"),
            ("raydist", "who made each reflection")]
    views = [("depth", "depth"), ("normal", "normal"), ("albedo", "albedo"), ("object", "object ids")]
    parts = []
    for title, names in (("The frame", main), ("G-buffer", views)):
        shown = [_image(folder / f"{n}.png", caption) for n, caption in names if (folder / f"{n}.png").exists()]
        if shown:
            parts.append(f"<h2>{title}</h2><div class=row>" + "".join(shown) + "</div>")
    ms = report.get("hybrid", {}).get("ms", {})
    rows = [(f"{k} (ms)", f"{v:.3f}") for k, v in ms.items()]
    for key in ("ssim", "rmse"):
        rows += [(f"{key.upper()} {k}", f"{v:.4f}") for k, v in report.get(key, {}).items()]
    return [*parts, "<h2>Figures</h2>" + _summary_table(rows)]


def _table_sections(folder: Path) -> list[str]:
    parts = ["<h2>Table</h2>" + _markdown_table((folder / "table.md").read_text())]
    if (folder / "plot.png").exists():
        parts.append(_image(folder / "plot.png", "time against dynamic triangles"))
    return parts


STYLE = ("body{font-family:sans-serif;margin:2em;max-width:1400px}figure{display:inline-block;margin:.5em}"
         "img{max-width:100%;image-rendering:pixelated}.row img{max-width:330px}table{border-collapse:collapse}"
         "td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px;text-align:left}")


# What a report reads of each file: key -> the type it must have (a list's items are checked as dicts
# with "frame" and "ms"); a file without them was not written by simbench, or was cut short.
_RUN_SHAPE = {"frames": list, "summary": dict}
_RENDER_SHAPE = {"hybrid": dict, "ssim": dict, "rmse": dict}


def _read(path: Path, shape: dict[str, type]) -> dict:
    """A result file, checked for what the report reads (InputError naming the file and key)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(str(path), "", f"expected a JSON file written by simbench ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(str(path), "", "expected a JSON object written by simbench")
    for key, kind in shape.items():
        if not isinstance(data.get(key), kind):
            raise InputError(str(path), key, f"expected {kind.__name__}, got {type(data.get(key)).__name__}")
    for i, record in enumerate(data.get("frames", [])):
        if not isinstance(record, dict) or not isinstance(record.get("ms"), dict) or "frame" not in record:
            raise InputError(str(path), f"frames[{i}]", "expected a frame's record (frame, ms)")
    return data


def write_report(folder: Path, out: Path) -> str:
    """The report of a `run`, `render` or `table` folder, written (atomically) to `out`; returns its kind."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(str(folder), "", "no such folder (expected the --out folder of a run, render or table)")
    if (folder / "metrics.json").exists():
        kind, data = "run", _read(folder / "metrics.json", _RUN_SHAPE)
        sections = _run_sections(folder, data)
    elif (folder / "render.json").exists():
        kind, data = "render", _read(folder / "render.json", _RENDER_SHAPE)
        sections = _render_sections(folder, data)
    elif (folder / "table.json").exists():
        kind = "table"
        sections = _table_sections(folder)
    else:
        raise InputError(str(folder), "", "expected metrics.json, render.json or table.json (a run, render or table)")
    title = f"simbench {kind}: {folder.name}"
    page = (f"<!doctype html><html lang=en><head><meta charset=utf-8><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body><h1>{html.escape(title)}</h1>" + "".join(sections)
            + "</body></html>\n")
    write_atomic(Path(out), page)
    return kind
