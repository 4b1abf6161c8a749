"""The one image decoder (cleanmap_train.data.images.load_image) and the readers built on it."""

import io

import datasets
import numpy as np
import pytest
from PIL import Image

from cleanmap_train.data.images import ImageDecodeError, load_image
from cleanmap_train.data.schema import FEATURES, empty_row, validate_dataset
from cleanmap_train.scoring.inputs import UnreadableImage, open_inputs


def _png(tmp_path, name="a.png", size=(40, 20), mode="RGB"):
    path = tmp_path / name
    Image.new(mode, size, 128).save(path)
    return path


def test_every_source_kind_decodes_to_one_mode(tmp_path):
    path = _png(tmp_path, mode="L")
    data = path.read_bytes()
    for source in (path, str(path), data, {"bytes": data, "path": None}, {"bytes": None, "path": str(path)},
                   Image.open(io.BytesIO(data))):
        im = load_image(source)
        assert im.mode == "RGB" and im.size == (40, 20)
        assert np.asarray(im)[0, 0].tolist() == [128, 128, 128]
    assert load_image(path, mode="L").mode == "L"


def test_max_side_shrinks_the_longest_side_only():
    data = io.BytesIO()
    Image.new("RGB", (300, 100)).save(data, format="PNG")
    assert load_image(data.getvalue(), max_side=150).size == (150, 50)
    assert load_image(data.getvalue(), max_side=400).size == (300, 100)  # never enlarged
    assert load_image(Image.new("RGB", (7, 301)), max_side=100).size == (2, 100)


def test_errors_are_one_type_naming_the_image(tmp_path):
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"not a jpeg")
    with pytest.raises(ImageDecodeError, match=r"^.*broken\.jpg: cannot read image: cannot identify image file"):
        load_image(broken)
    with pytest.raises(ImageDecodeError, match=r"^row 3 \(id 'x'\): cannot read image: cannot identify image file"):
        load_image({"bytes": b"junk", "path": "x.png"}, "row 3 (id 'x')")
    with pytest.raises(ImageDecodeError, match=r"^x\.png: cannot read image: cannot identify"):
        load_image({"bytes": b"junk", "path": "x.png"})  # the path names undecodable bytes
    with pytest.raises(ImageDecodeError, match=r"^gone\.png: cannot read image: \[Errno 2\] No such file"):
        load_image("gone.png")
    with pytest.raises(ImageDecodeError, match=r"^image bytes: cannot read image: no image data \(neither"):
        load_image({"bytes": None, "path": None})
    with pytest.raises(ImageDecodeError, match=r"^image: cannot read image: no image data \(got int\)"):
        load_image(3)
    truncated = tmp_path / "cut.png"
    truncated.write_bytes(_png(tmp_path, "whole.png", (200, 200)).read_bytes()[:200])
    with pytest.raises(ImageDecodeError, match="cut.png: cannot read image"):
        load_image(truncated)  # decoded now, not later inside a model call
    assert issubclass(ImageDecodeError, ValueError)


def test_scoring_inputs_keep_their_error_class(tmp_path):
    broken = tmp_path / "bad.png"
    broken.write_bytes(b"junk")
    inputs = open_inputs([broken])
    with pytest.raises(UnreadableImage, match=r"bad\.png: cannot read image: cannot identify") as e:
        inputs.load(inputs[0])
    assert isinstance(e.value, ImageDecodeError)


def test_validate_dataset_names_the_row_of_an_undecodable_image():
    row = empty_row()
    row.update(id="x", image={"bytes": b"junk", "path": None}, visibility=5)
    ds = datasets.Dataset.from_list([row], features=FEATURES)
    problems = validate_dataset(ds)
    assert len(problems) == 1
    assert problems[0].startswith("row 0 (id 'x'): image: cannot read image: cannot identify image file")
