"""Helpers shared by the data tests (imported by name; pytest puts this folder on sys.path)."""

from pathlib import Path

import numpy as np
import pyarrow as pa

from cleanmap_train.data.scenes import render_scene, sample_scene

REPO = Path(__file__).resolve().parents[2]
REAL = REPO / "fixtures" / "real_images"
TUSIMPLE_IMAGES = REAL / "tusimple_lanenet" / "image"
TUSIMPLE_MASKS = REAL / "tusimple_lanenet" / "gt_binary_image"


def render(seed: int, lighting: str = "day", size: int = 96):
    """A clean procedural scene (Frame with lane mask and depth)."""
    rng = np.random.default_rng([seed, 0, 0])
    return render_scene(sample_scene(rng, lighting), size, rng)


def bare_dataset(out: Path, paths: list[str], **fields) -> Path:
    """A ``save_to_disk`` folder whose row ``k`` has id ``r{k}``, the given label ``fields`` and image
    ``{"bytes": None, "path": paths[k]}`` (``save_to_disk`` embeds the bytes of a path it can read,
    so the arrow file is rewritten, as a hand-made dataset would be)."""
    from cleanmap_train.data.schema import empty_row
    from cleanmap_train.data.synth import rows_to_dataset

    rows = []
    for k in range(len(paths)):
        row = empty_row()
        row.update(id=f"r{k}", image={"bytes": b"replaced below by a bare path", "path": None}, **fields)
        rows.append(row)
    rows_to_dataset(rows).save_to_disk(str(out))
    (arrow,) = out.glob("data-*.arrow")
    table = pa.ipc.open_stream(arrow.read_bytes()).read_all()
    field = table.schema.field("image")
    bare = pa.array([{"bytes": None, "path": p} for p in paths], type=field.type)
    table = table.set_column(table.schema.get_field_index("image"), field, bare)
    with pa.OSFile(str(arrow), "wb") as sink, pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return out
