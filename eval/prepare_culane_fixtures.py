"""Make ``fixtures/real_images/culane_clips`` from CULane clips: every frame with the recorder's clock
cropped off and downscaled (``cleanmap_train.data.culane_clips.prepare_frame``), its ``.lines.txt``
cropped and scaled alike, and the split by clip (``split.json``; data_cards/real_fixtures.md).

    python eval/prepare_culane_fixtures.py --day DAY_DIR --night NIGHT_DIR \
        --out fixtures/real_images/culane_clips

``DAY_DIR`` holds ``driver_161_90frame/06030819_0755.MP4/*.jpg`` and ``.../06030822_0756.MP4/*.jpg``
(with ``.lines.txt``), ``NIGHT_DIR`` ``nightblur05312336_0004.MP4/*.jpg``. The first day clip trains,
except its last :data:`GAP_FRAMES` frames (the second clip follows it on the same drive, so those
frames are about as close to the held-out clip's first frames as neighbouring frames are); the
second day clip and the night clip are held out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cleanmap_train.data.culane_clips import FIXTURE_SCALE, SPLIT_FILE, prepare_frame

TRAIN_CLIP = "driver_161_90frame/06030819_0755.MP4"
HELDOUT_DAY_CLIP = "driver_161_90frame/06030822_0756.MP4"
NIGHT_CLIP = "nightblur05312336_0004.MP4"
#: Frames at the end of the training clip used nowhere (30 s of driving at one frame per 6 s).
GAP_FRAMES = 5
RULE = (f"By clip, fixed once. Train: day clip {TRAIN_CLIP} less its last {GAP_FRAMES} frames (excluded: the "
        f"held-out clip {HELDOUT_DAY_CLIP} continues the same drive, so they neighbour its first frames). "
        f"Held out: every frame of day clip {HELDOUT_DAY_CLIP} and of night clip {NIGHT_CLIP}. "
        "Frames are cropped above the recorder's clock (rows 550-589 of 590 removed) and scaled by "
        f"{FIXTURE_SCALE}; lines alike.")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--day", type=Path, required=True, help="folder holding driver_161_90frame/")
    p.add_argument("--night", type=Path, required=True, help="folder holding nightblur05312336_0004.MP4/")
    p.add_argument("--out", type=Path, default=Path("fixtures/real_images/culane_clips"))
    args = p.parse_args()
    split = {"rule": RULE, "train": [], "heldout": [], "excluded": []}
    for src_dir, clip, side, cond in ((args.day, TRAIN_CLIP, "train", "clear_day"),
                                      (args.day, HELDOUT_DAY_CLIP, "heldout", "clear_day"),
                                      (args.night, NIGHT_CLIP, "heldout", "night")):
        group = "night" if cond == "night" else "day"
        frames = sorted((src_dir / clip).glob("*.jpg"))
        if not frames:
            raise SystemExit(f"{src_dir / clip}: no frames")
        for k, src in enumerate(frames):
            rel = f"{group}/{clip}/{src.name}"
            if side == "train" and k >= len(frames) - GAP_FRAMES:
                split["excluded"].append(rel)  # named, not copied
                continue
            prepare_frame(src, src.with_name(f"{src.stem}.lines.txt"), args.out / rel)
            split[side].append({"image": rel, "condition": cond})
    lines = ['{"rule": ' + json.dumps(split["rule"]) + ","]
    for side in ("train", "heldout"):
        lines.append(f' "{side}": [\n' + ",\n".join("  " + json.dumps(e) for e in split[side]) + "\n ],")
    lines.append(' "excluded": ' + json.dumps(split["excluded"]) + "}")
    (args.out / SPLIT_FILE).write_text("\n".join(lines) + "\n")
    print(f"wrote {sum(len(split[s]) for s in ('train', 'heldout'))} frames and "
          f"{args.out / SPLIT_FILE} (train {len(split['train'])}, held out {len(split['heldout'])}, "
          f"excluded {len(split['excluded'])})")


if __name__ == "__main__":
    main()
