"""Real photos with road-region masks: the paint found inside and along the road, the fixed
train / held-out split of the fixtures, and bad input."""

import hashlib
import json
import re
import shutil
from collections import Counter

import cv2
import numpy as np
import pytest
from data_helpers import REAL
from PIL import Image

from cleanmap_train.data.images import ImageDecodeError
from cleanmap_train.data.paint import MIN_PAINT_PIXELS, road_paint_mask, road_search_region
from cleanmap_train.data.photos import PhotoError, PhotoPair, degrade_photos, load_photo, read_mask
from cleanmap_train.data.real_split import heldout_photos, load_real_split, training_photo_pairs
from cleanmap_train.data.visibility import measure_visibility

CRACKS = REAL / "cracks_potholes_br"
#: A training photo: a fresh yellow double centre line and a white edge line on dark asphalt.
PHOTO = "919545_RS_290_290RS294095_31175"


def cracks_pair(stem=PHOTO):
    return PhotoPair(CRACKS / "images" / f"{stem}.jpg", CRACKS / "road_masks" / f"{stem}.png", "road")


def segment(photo_id):
    """The survey segment of a Cracks-and-Potholes photo: its name less the leading id and the trailing distance."""
    return re.sub(r"_\d+$", "", re.sub(r"^\d+_", "", photo_id.rsplit("/", 1)[-1].rsplit(".", 1)[0]))


# --------------------------------------------------------------------------- the split
def test_split_is_disjoint_complete_and_stable():
    split = load_real_split()
    train, held = [p.id for p in split.train], [p.id for p in split.heldout]
    assert len(train) == 237 and len(held) == 100 and not set(train) & set(held)
    assert Counter(p.folder for p in split.heldout) == {"cracks_potholes_br": 86, "udacity_highway": 8,
                                                        "tusimple_lanenet": 6}
    assert Counter(p.folder for p in split.train) == {"cracks_potholes_br": 236, "culane_sample": 1}
    # the committed list, not a draw: the same ids in the same order every time
    assert held[0] == "cracks_potholes_br/images/1014587_RS_386_386RS124739_29860.jpg"
    assert held[-1] == "udacity_highway/test6.jpg" and train[-1] == "culane_sample/culane_test_image.jpg"
    assert hashlib.sha256("\n".join(held).encode()).hexdigest()[:16] == "22bdfccca76c61fa"
    assert [p.id for p in heldout_photos()] == held
    assert training_photo_pairs() == [p.pair for p in split.train]
    # every fixture photo of these folders is on exactly one side (the CULane night clip is the lane
    # questions' fixture, the ACDC frames the operators' real references: not part of the daytime split)
    listed = Counter(train + held)
    on_disk = [p.relative_to(REAL).as_posix() for p in sorted(REAL.glob("*/**/*.jpg"))
               if not p.relative_to(REAL).as_posix().startswith(("culane_night_clip/", "acdc_conditions/", "culane_clips/"))]
    assert sorted(listed) == sorted(on_disk) and set(listed.values()) == {1}
    # whole survey segments are held out: no held-out photo has a neighbour frame in training
    held_segments = {segment(i) for i in held if i.startswith("cracks")}
    assert held_segments == {"RS_386_386RS124739", "DF_251_251BDF0490", "ES_259_259ES000000"}
    assert not held_segments & {segment(i) for i in train if i.startswith("cracks")}


def test_training_pairs_have_masks_of_the_right_kind():
    pairs = training_photo_pairs()
    assert Counter(p.mask_kind for p in pairs) == {"road": 236, "lane": 1}
    assert all(p.image.is_file() and p.mask.is_file() and p.image.stem == p.mask.stem for p in pairs
               if p.mask_kind == "road")
    held = heldout_photos()
    assert sum(p.pair is None for p in held) == 8  # the Udacity frames have no mask
    assert {p.pair.mask_kind for p in held if p.pair} == {"road", "lane"}


def _split_root(tmp_path, split):
    root = tmp_path / "real"
    (root / "a").mkdir(parents=True)
    shutil.copy(CRACKS / "images" / f"{PHOTO}.jpg", root / "a" / "x.jpg")
    shutil.copy(CRACKS / "road_masks" / f"{PHOTO}.png", root / "a" / "x.png")
    shutil.copy(CRACKS / "images" / f"{PHOTO}.jpg", root / "a" / "y.jpg")
    (root / "split.json").write_text(split if isinstance(split, str) else json.dumps(split))
    return root


def test_bad_splits_name_the_file(tmp_path):
    x = {"image": "a/x.jpg", "mask": "a/x.png", "mask_kind": "road"}
    ok = _split_root(tmp_path, {"train": [x], "heldout": [{"image": "a/y.jpg"}]})
    assert [p.id for p in heldout_photos(ok)] == ["a/y.jpg"] and training_photo_pairs(ok)[0].mask_kind == "road"
    cases = [({"train": [x], "heldout": [{"image": "a/x.jpg"}]}, "a/x.jpg is listed in train and again in heldout"),
             ({"train": [{"image": "a/y.jpg"}], "heldout": [x]}, r"train\[0\]: a training photo needs a mask"),
             ({"train": [], "heldout": [{"image": "a/z.jpg"}]}, r"heldout\[0\]: .*a/z.jpg: no such photo"),
             ({"train": [dict(x, mask="a/nope.png")], "heldout": [{"image": "a/y.jpg"}]}, "a/nope.png: no such mask"),
             ({"train": [dict(x, mask_kind="paint")], "heldout": [{"image": "a/y.jpg"}]}, "mask_kind must be one of"),
             ({"train": [x], "heldout": []}, "no held-out photos"),
             # paths from the file stay inside the fixtures folder (the photo exists: it is read from outside)
             ({"train": [x], "heldout": [{"image": "../../0/real/a/y.jpg"}]}, r"heldout\[0\]: image .* leads outside"),
             ({"train": [dict(x, mask="/etc/passwd")], "heldout": [{"image": "a/y.jpg"}]},
              r"train\[0\]: mask '/etc/passwd' is an absolute path"),
             ({"train": [x]}, "expected an object with lists 'train' and 'heldout'"),
             ("{not json", r"not valid JSON \(line 1: "), ("[" * 100_000, "nested deeper than 100")]
    for k, (split, message) in enumerate(cases):
        root = _split_root(tmp_path / str(k), split)
        with pytest.raises(PhotoError, match=message) as e:
            load_real_split(root)
        assert str(root / "split.json") in str(e.value)
    with pytest.raises(PhotoError, match="nothing/split.json: no such split file"):
        load_real_split(tmp_path / "nothing")


# --------------------------------------------------------------------------- paint from a road mask
def test_road_paint_mask_is_paint_inside_the_widened_road_region():
    pair = cracks_pair()
    image = np.asarray(Image.open(pair.image).convert("RGB"))
    road = read_mask(pair, image.shape[:2])
    assert image.shape == (160, 256, 3) and 0.5 < road.mean() < 0.55
    region = road_search_region(road)
    paint = road_paint_mask(image, road)
    assert 2000 < paint.sum() < 5000  # the two lines (measured 3326 px): a few percent of the image
    assert not (paint & ~region).any()  # within the dilated road region ...
    assert (paint & ~road).sum() > 0.5 * paint.sum()  # ... and mostly along its edges, where these lines run
    assert paint.sum() < 0.15 * region.sum()  # lines, not the road
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2Lab).astype(np.float64)
    light, yellow = lab[..., 0] * 100 / 255, lab[..., 2] - 128
    asphalt = road & ~cv2.dilate(paint.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    assert light[paint].mean() - light[asphalt].mean() > 25  # measured 39 L* units brighter than the asphalt
    left, right = paint[:, :128], paint[:, 128:]
    assert left.sum() > 500 and right.sum() > 500  # yellow centre line on the left, white edge on the right
    assert yellow[:, :128][left].mean() > 30 and yellow[:, 128:][right].mean() < 15
    # as a training frame: the paint survives the resize to the model's input and is clearly visible
    frame = load_photo(pair, image_size=128)
    assert frame.image.shape == (128, 128, 3) and frame.lane_mask.sum() > 300
    assert measure_visibility(frame.image, frame.lane_mask).score >= 5


def test_degrade_photos_with_road_masks():
    pairs = [cracks_pair(), cracks_pair("1007599_RS_386_386RS289112_28920")]
    ds = degrade_photos(pairs, 2, seed=3, image_size=96)
    assert len(ds) == 4 and ds["id"][:2] == [f"{PHOTO}-s3-000", f"{PHOTO}-s3-001"]
    assert ds["source"] == [f"degraded:{PHOTO}.jpg"] * 2 + ["degraded:1007599_RS_386_386RS289112_28920.jpg"] * 2
    assert all(0 <= v <= 10 for v in ds["visibility"]) and ds[0]["image"].size == (96, 96)
    again = degrade_photos(pairs, 2, seed=3, image_size=96)
    assert again["visibility"] == ds["visibility"] and again[3]["image"].tobytes() == ds[3]["image"].tobytes()


def test_bad_road_masks_name_the_file(tmp_path):
    pair = cracks_pair()
    with pytest.raises(ValueError, match="mask_kind must be one of"):
        PhotoPair(pair.image, pair.mask, "paint")
    # a road mask read as a lane mask is refused, and says what it may be
    with pytest.raises(PhotoError, match=r"road_masks/.*marks 52% of the image as lane.*mask_kind 'road'"):
        load_photo(PhotoPair(pair.image, pair.mask))
    small = tmp_path / "small.png"
    Image.fromarray(np.pad(np.full((4, 4), 255, np.uint8), ((0, 156), (0, 252)))).save(small)
    with pytest.raises(PhotoError, match=r"small.png: marks only 0.0% of the image as road"):
        load_photo(PhotoPair(pair.image, small, "road"))
    wrong = tmp_path / "wrong.png"
    Image.fromarray(np.full((100, 100), 255, np.uint8)).save(wrong)
    with pytest.raises(PhotoError, match=r"wrong.png: mask size \(100, 100\) differs from .*\(256, 160\)"):
        load_photo(PhotoPair(pair.image, wrong, "road"))
    empty = tmp_path / "empty.png"
    Image.fromarray(np.zeros((160, 256), np.uint8)).save(empty)
    with pytest.raises(PhotoError, match="empty.png: the road mask is empty"):
        load_photo(PhotoPair(pair.image, empty, "road"))
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"not a jpeg")
    with pytest.raises(ImageDecodeError, match="broken.jpg: cannot read image: cannot identify image file"):
        load_photo(PhotoPair(broken, pair.mask, "road"))
    plain = tmp_path / "plain.png"
    Image.fromarray(np.full((160, 256, 3), 90, np.uint8)).save(plain)  # a grey road without paint
    with pytest.raises(PhotoError, match="plain.png: no lane paint found inside or along the road region"):
        load_photo(PhotoPair(plain, pair.mask, "road"))
    assert MIN_PAINT_PIXELS == 20


def test_degrade_frames_is_degrade_photos_for_loaded_photos():
    from cleanmap_train.data.frame import Frame
    from cleanmap_train.data.photos import degrade_frames

    pair = cracks_pair()
    a = degrade_photos([pair], 2, seed=3, image_size=64)
    b = degrade_frames([(pair.image.name, load_photo(pair, 64))], 2, seed=3)
    assert a["id"] == b["id"] and a["source"] == b["source"] and a["visibility"] == b["visibility"]
    assert [im.tobytes() for im in a["image"]] == [im.tobytes() for im in b["image"]]
    bare = Frame(image=np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(PhotoError, match="^x.png: no paint mask"):
        degrade_frames([("x.png", bare)], 1, seed=0)
