"""Real CULane clips with lane labels (docs/method.md, "Lane pretraining" and "Evaluation"): the
clock-free fixture frames, their fixed split by clip, and dataset rows for them.

Every CULane frame (1640x590) carries the recorder's clock burned into its bottom edge, left of
centre (white digits in rows 565-589, columns about 437-520 on all 71 CULane frames measured).
A scorer shown it can learn to read the time (day or night) instead of the road, so the frames
are used only with that band cropped away: :func:`crop_clock_band` keeps the top
:data:`CLOCK_KEEP_FRACTION` of the rows (550 of 590, a 15-row margin above the digits), and
:func:`crop_lines` drops the lane points below the cut (the kept rows keep their coordinates).
:func:`prepare_frame` does both and downscales (``scale``, lines scaled alike); the repository's
fixtures ``fixtures/real_images/culane_clips`` were made with it (``eval/prepare_culane_fixtures.py``),
so every use of them sees the cropped frame.

The split (``culane_clips/split.json``, :func:`load_culane_split`) is by clip: consecutive frames
of a clip are near-copies, so a clip is on one side only (checked: a clip folder on both sides is
an error). ``excluded`` lists frames used nowhere (a gap between two clips of one drive).

:func:`culane_rows` turns frames into rows of :data:`~.schema.FEATURES`: the lanes from the
``.lines.txt`` (:mod:`.lane_importers`, sides and measured ``visible`` flags), the ``condition``
of the split entry, and only the factor labels the frame's condition settles
(:data:`CONDITION_LABELS`: no rain, snow, fog or sandstorm on these dry frames; the night-only
blur prompts absent by day). Everything a look at the photo cannot settle is null: blur, the
illumination severity, occlusion by the real traffic, paint wear, and ``visibility`` (its label
compares the paint with the road where the paint was before any degradation; on a real frame the
paint under a vehicle is unknown, so the measure would see only the uncovered paint and call an
occluded lane clear).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import datasets
import numpy as np

from ..paths import PathOutsideRoot, inside
from .images import load_image
from .lane_annotations import annotation_from_line_masks, dump_lanes, parse_lanes
from .lane_importers import CULANE_SOURCE, line_bands, read_culane_lines
from .photos import PhotoError
from .real_split import read_split_json
from .schema import empty_row
from .synth import encode_png, rows_to_dataset

#: The rows of a CULane frame kept above the clock band (550 of 590 rows).
CLOCK_KEEP_FRACTION = 550 / 590
#: The fixtures' downscale factor (1640x590 -> crop 1640x550 -> 656x220).
FIXTURE_SCALE = 0.4
#: The fixture folder under ``fixtures/real_images`` and its split file.
CULANE_CLIPS_DIR = "culane_clips"
SPLIT_FILE = "split.json"
SIDES = ("train", "heldout")
#: Conditions a split entry may carry (the generator's vocabulary, :data:`~.conditions.CONDITIONS`).
CULANE_CONDITIONS = ("clear_day", "night")
#: Factor labels the condition of these frames settles (all dry, no weather); every other factor
#: stays null (see the module docstring).
_NO_WEATHER = {"rain": 0, "snow": 0, "fog": 0, "sandstorm": 0}
CONDITION_LABELS: dict[str, dict[str, int]] = {
    "clear_day": {**_NO_WEATHER, "blur_night": 0, "blur_streetlight": 0},
    "night": {**_NO_WEATHER, "blur_day": 0},
}


def clock_keep_rows(height: int) -> int:
    """How many top rows of a CULane frame of ``height`` rows lie above the clock band."""
    return int(round(height * CLOCK_KEEP_FRACTION))


def crop_clock_band(image: np.ndarray) -> np.ndarray:
    """(H, W, ...) CULane frame -> its top :func:`clock_keep_rows` rows (the clock cut off)."""
    return np.ascontiguousarray(np.asarray(image)[:clock_keep_rows(np.asarray(image).shape[0])])


def crop_lines(lines: Sequence[Sequence[tuple[float, float]]], keep_rows: int, scale: float = 1.0,
               width: int | None = None) -> list[list[tuple[float, float]]]:
    """Lane points (pixels of the uncropped frame) -> those above row ``keep_rows`` (and, given the
    frame's ``width``, inside its columns: CULane extends some lanes past the sides), times
    ``scale``; lanes left with fewer than two points are dropped."""
    out = []
    for pts in lines:
        kept = [(x * scale, y * scale) for x, y in pts
                if 0 <= y < keep_rows and (width is None or 0 <= x <= width - 1)]
        if len(kept) >= 2:
            out.append(kept)
    return out


def write_culane_lines(path: Path, lines: Sequence[Sequence[tuple[float, float]]]) -> None:
    """Write lanes in CULane's ``.lines.txt`` format (one lane a line, ``x y x y ...``, 2 decimals)."""
    path.write_text("".join(" ".join(f"{x:.2f} {y:.2f}" for x, y in pts) + "\n" for pts in lines))


def prepare_frame(src_image: Path, src_lines: Path, dst_image: Path, scale: float = FIXTURE_SCALE,
                  quality: int = 90) -> tuple[int, int]:
    """Crop the clock band off a CULane frame, resize by ``scale`` (OpenCV INTER_AREA) and write it
    as JPEG ``dst_image`` with its lanes (cropped and scaled alike) beside it; returns (W, H)."""
    image = np.array(load_image(src_image, str(src_image), mode="RGB"))
    keep = clock_keep_rows(image.shape[0])
    cropped = crop_clock_band(image)
    w, h = int(round(cropped.shape[1] * scale)), int(round(cropped.shape[0] * scale))
    small = cv2.resize(cropped, (w, h), interpolation=cv2.INTER_AREA)
    dst_image.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover - OpenCV fails only on invalid arrays
        raise RuntimeError(f"{dst_image}: JPEG encoding failed")
    dst_image.write_bytes(buf.tobytes())
    write_culane_lines(dst_image.with_name(f"{dst_image.stem}.lines.txt"),
                       crop_lines(read_culane_lines(src_lines), keep, scale, image.shape[1]))
    return w, h


# --------------------------------------------------------------------------- split
@dataclass(frozen=True)
class CulaneFrame:
    """One frame of the split: ``id`` its path under the fixtures folder (POSIX), ``clip`` the
    folder holding it (one recording), ``lines`` its ``.lines.txt``, ``condition`` its condition."""

    id: str
    image: Path
    lines: Path
    clip: str
    condition: str


@dataclass(frozen=True)
class CulaneSplit:
    root: Path
    rule: str
    train: tuple[CulaneFrame, ...]
    heldout: tuple[CulaneFrame, ...]
    excluded: tuple[str, ...]

    @property
    def frames(self) -> tuple[CulaneFrame, ...]:
        return self.train + self.heldout


def default_root() -> Path:
    """``fixtures/real_images/culane_clips`` of the repository (an editable install)."""
    from .real_split import DEFAULT_REAL_ROOT

    return DEFAULT_REAL_ROOT / CULANE_CLIPS_DIR


def _frame(root: Path, where: str, e) -> CulaneFrame:
    if not isinstance(e, dict) or not isinstance(e.get("image"), str) or set(e) != {"image", "condition"}:
        raise PhotoError(f"{where}: expected {{'image': path, 'condition': ...}}, got {e!r}")
    if e["condition"] not in CULANE_CONDITIONS:
        raise PhotoError(f"{where}: condition must be one of {CULANE_CONDITIONS}, got {e['condition']!r}")
    try:
        image = inside(root, e["image"], what="image")
        lines = inside(root, Path(e["image"]).parent / f"{Path(e['image']).stem}.lines.txt", what="lines")
    except PathOutsideRoot as err:
        raise PhotoError(f"{where}: {err}") from None
    for p, what in ((image, "frame"), (lines, "lane file")):
        if not p.is_file():
            raise PhotoError(f"{where}: {p}: no such {what}")
    rel = Path(e["image"]).as_posix()
    return CulaneFrame(rel, image, lines, Path(rel).parent.as_posix(), e["condition"])


def load_culane_split(root: str | Path | None = None) -> CulaneSplit:
    """Read and check ``root / split.json`` (default :func:`default_root`).

    Raises :class:`~.photos.PhotoError` naming the file for a missing or malformed split, a frame
    or ``.lines.txt`` that does not exist, a frame listed twice, a clip (a frame's folder) on
    both sides, or an excluded frame that is also used.
    """
    root = Path(root) if root is not None else default_root()
    path = root / SPLIT_FILE
    data = read_split_json(path, "the CULane clip fixtures")
    sides = {s: tuple(_frame(root, f"{path}: {s}[{k}]", e) for k, e in enumerate(data[s])) for s in SIDES}
    excluded = tuple(data.get("excluded", []))
    seen: dict[str, str] = {}
    clip_side: dict[str, str] = {}
    for side in SIDES:
        for f in sides[side]:
            if f.id in seen:
                raise PhotoError(f"{path}: {f.id} is listed in {seen[f.id]} and again in {side}")
            seen[f.id] = side
            if clip_side.setdefault(f.clip, side) != side:
                raise PhotoError(f"{path}: clip {f.clip} has frames in both train and heldout; "
                                 "split by clip (its frames are near-copies)")
    used = sorted(set(excluded) & set(seen))
    if used:
        raise PhotoError(f"{path}: excluded frame(s) {', '.join(used)} are also in the split")
    if not sides["heldout"]:
        raise PhotoError(f"{path}: no held-out frames")
    return CulaneSplit(root, str(data.get("rule", "")), sides["train"], sides["heldout"], excluded)


# --------------------------------------------------------------------------- rows
def frame_row(frame: CulaneFrame, image_size: int | None = None, id_prefix: str = f"{CULANE_CLIPS_DIR}/") -> dict:
    """The dataset row of one frame (see the module docstring). The lanes are measured at the
    frame's own resolution; ``image_size`` then stores the image as a PNG square of that side
    (the lane points are fractions of the image, so they hold at any size), else the file bytes."""
    image = np.array(load_image(frame.image, str(frame.image), mode="RGB"))
    h, w = image.shape[:2]
    lines = [[(x, y) for x, y in pts if 0 <= x <= w - 1 and 0 <= y <= h - 1] for pts in read_culane_lines(frame.lines)]
    lines = [p for p in lines if len(p) >= 2]
    norm = [tuple((x / (w - 1), y / (h - 1)) for x, y in p) for p in lines]
    ann = annotation_from_line_masks(image, line_bands((h, w), lines), points=norm)
    if image_size is not None:
        data = encode_png(cv2.resize(image, (image_size, image_size), interpolation=cv2.INTER_AREA))
    else:
        data = frame.image.read_bytes()
    row = empty_row()
    row.update(CONDITION_LABELS[frame.condition])
    row.update(id=f"{id_prefix}{frame.id}", image={"bytes": data, "path": None}, lanes=dump_lanes(ann),
               source=CULANE_SOURCE, condition=frame.condition)
    return row


def culane_rows(frames: Sequence[CulaneFrame], image_size: int | None = None) -> datasets.Dataset:
    """Rows of :data:`~.schema.FEATURES` for ``frames`` (:func:`frame_row`)."""
    return rows_to_dataset([frame_row(f, image_size) for f in frames])


def training_rows(root: str | Path | None = None, image_size: int | None = None) -> datasets.Dataset:
    """The *training* side of the split as dataset rows (never a held-out or excluded frame)."""
    return culane_rows(load_culane_split(root).train, image_size)


def annotated_visible_count(lanes_json: str) -> int:
    """The number of a row's annotated lines measured visible: CULane's answer to "how many lane
    lines can you see" as far as it annotates (at most four lines, the ego lane's and the next
    ones out; a wider road shows more)."""
    return sum(bool(ln.visible) for ln in parse_lanes(lanes_json).lines)
