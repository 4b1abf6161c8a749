"""Hostile and broken images: huge 1-bit and 16-bit PNGs are reduced in strips (bounded memory), a
16-bit PNG is scaled to 8 bits instead of clipped, links that lead nowhere become error rows."""

import io
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from cleanmap_train.data.images import DECODE_MAX_SIDE, ImageDecodeError, load_image
from cleanmap_train.scoring.inputs import InputError, UnreadableImage, open_inputs

pytestmark = pytest.mark.filterwarnings("ignore::PIL.Image.DecompressionBombWarning")

# the decode's peak memory, measured in a fresh process: VmHWM, the peak RSS of this process's own
# address space (ru_maxrss would carry the forking parent's peak across exec)
_PEAK = """
import sys
from PIL import Image

def hwm():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))

Image.MAX_IMAGE_PIXELS = None
import numpy
from cleanmap_train.data.images import load_image
before = hwm()
if sys.argv[2] == "load_image":
    im = load_image(sys.argv[1])
else:  # what the package did before: decode at full size, convert, then shrink
    with Image.open(sys.argv[1]) as raw:
        raw.load()
        im = raw.convert("RGB")
print(im.size[0], im.size[1], (hwm() - before) // 1024)
"""


def _peak(path, how):
    out = subprocess.run([sys.executable, "-c", _PEAK, str(path), how], capture_output=True, text=True, check=True)
    w, h, mb = map(int, out.stdout.split())
    return (w, h), mb


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_a_huge_one_bit_png_is_reduced_before_it_is_converted(tmp_path):
    path = tmp_path / "huge.png"
    im = Image.new("1", (13000, 13000), 0)
    im.paste(1, (0, 0, 13000, 6500))  # top half white
    im.save(path)
    del im
    assert path.stat().st_size < 100_000
    size, mb = _peak(path, "load_image")
    assert size == (3250, 3250) and max(size) <= DECODE_MAX_SIDE  # reduce(4): the first factor under the limit
    _, full_mb = _peak(path, "full")
    assert full_mb > 500, (mb, full_mb)  # 13000^2 RGB is 676 MB: the probe's 2 GB peak came from here
    assert mb < 250 and mb < full_mb / 3, (mb, full_mb)  # the decoded 1-bit image (169 MB) and small strips
    with Image.open(path) as raw:  # the strips give what one reduce of the whole 8-bit image gives
        assert np.array_equal(np.asarray(load_image(path, mode="L")), np.asarray(raw.convert("L").reduce(4)))
    small = load_image(path, max_side=256)
    a = np.asarray(small)
    assert small.size == (256, 256) and a[:100].min() == 255 and a[-100:].max() == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_a_huge_16_bit_png_is_scaled_and_reduced_in_strips(tmp_path):
    path = tmp_path / "deep.png"
    a = np.zeros((10000, 10000), np.uint16)
    a[:5000] = 40000
    Image.fromarray(a).save(path)
    del a
    assert path.stat().st_size < 400_000
    size, mb = _peak(path, "load_image")
    decoded_mb = 10000 * 10000 * 2 // 2**20  # 190 MB as I;16; one 32-bit copy of it alone is 381 MB
    assert size == (3334, 3334)  # reduce(3): the first factor under DECODE_MAX_SIDE
    assert mb < decoded_mb + 100, (mb, decoded_mb)  # was 1.7 GB: full-size uint32 copies before the reduction
    rgb = np.asarray(load_image(path))
    assert rgb[:1666].min() == rgb[:1666].max() == round(40000 / 257) and rgb[1667:].max() == 0


def test_strips_give_what_one_reduction_of_the_whole_image_gives():
    from cleanmap_train.data.images import _scaled, _shrink

    rng = np.random.default_rng(0)
    deep = Image.fromarray(rng.integers(0, 65536, (1003, 777), dtype=np.uint16))
    assert deep.mode == "I;16"
    b = io.BytesIO()
    deep.save(b, "PNG")
    want = _shrink(_scaled(deep, 65535).reduce(9), 111)  # the whole image scaled to 8 bits, reduced, resized
    assert np.array_equal(np.asarray(load_image(b.getvalue(), mode="L", max_side=111)), np.asarray(want))


def test_a_large_jpeg_is_decoded_at_a_reduced_scale(tmp_path):
    path = tmp_path / "big.jpg"
    Image.new("RGB", (5000, 2500), (90, 120, 200)).save(path, quality=90)
    im = load_image(path)
    assert im.size == (2500, 1250)  # draft: DCT scale 1/2, the first scale under DECODE_MAX_SIDE
    assert np.abs(np.asarray(im).astype(int) - [90, 120, 200]).max() <= 3
    assert load_image(path, max_side=300).size == (300, 150)


def test_a_16_bit_png_is_scaled_not_clipped(tmp_path):
    a = (np.arange(256 * 4, dtype=np.uint32).reshape(4, 256) * 64).astype(np.uint16)  # 0 .. 65472
    path = tmp_path / "deep.png"
    Image.fromarray(a).save(path)
    with Image.open(path) as raw:
        assert raw.mode == "I;16"
        assert (np.asarray(raw.convert("RGB"))[..., 0] == 255).mean() > 0.99  # what convert("RGB") gives
    rgb = np.asarray(load_image(path))
    want = np.round(a.astype(np.float64) / 257)
    assert rgb.shape == (4, 256, 3) and np.array_equal(rgb[..., 0], want) and np.array_equal(rgb[..., 2], want)
    assert (rgb == 255).mean() < 0.01
    assert np.array_equal(np.asarray(load_image(Image.open(path), mode="L")), want)


def test_32_bit_and_float_images_fit_or_are_refused(tmp_path):
    Image.fromarray(np.full((4, 4), 200, np.int32), mode="I").save(tmp_path / "i8.tif")
    assert np.asarray(load_image(tmp_path / "i8.tif", mode="L")).max() == 200  # values of 8 bits stay
    Image.fromarray(np.full((4, 4), 70000, np.int32), mode="I").save(tmp_path / "i32.tif")
    with pytest.raises(ImageDecodeError, match=r"i32.tif: cannot read image: 32-bit integer pixels from 70000"):
        load_image(tmp_path / "i32.tif")
    Image.fromarray(np.full((4, 4), 0.5, np.float32), mode="F").save(tmp_path / "f.tif")
    with pytest.raises(ImageDecodeError, match="floating-point pixels"):
        load_image(tmp_path / "f.tif")


def test_links_that_lead_nowhere_are_listed_and_unreadable(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    Image.new("RGB", (8, 8)).save(d / "ok.png")
    (d / "loop.jpg").symlink_to(d / "loop.jpg")
    (d / "gone.png").symlink_to(tmp_path / "nothing.png")
    inputs = open_inputs(d)
    assert [i.id for i in inputs] == ["gone.png", "loop.jpg", "ok.png"]
    assert inputs.load(inputs[2]).size == (8, 8)
    for item in inputs.items[:2]:
        with pytest.raises(UnreadableImage, match="a symbolic link that leads to no file"):
            inputs.load(item)


def test_a_file_list_entry_leading_out_of_its_folder_is_refused_with_its_line(tmp_path):
    (tmp_path / "lists").mkdir()
    Image.new("RGB", (8, 8)).save(tmp_path / "lists" / "a.png")
    Image.new("RGB", (8, 8)).save(tmp_path / "b.png")
    lst = tmp_path / "lists" / "files.txt"
    lst.write_text("# images\na.png\n../b.png\n")
    with pytest.raises(InputError, match=r"files.txt line 3: image '../b.png' leads outside"):
        open_inputs(lst)
    lst.write_text(f"a.png\n{tmp_path / 'b.png'}\n")  # an absolute path is the list format's own
    assert [i.id for i in open_inputs(lst)] == ["a.png", str(tmp_path / "b.png")]


def test_score_writes_an_error_row_for_a_symlink_loop(tmp_path, capsys):
    """End to end with a registered stand-in scorer: every listed image has a row, the loop an error row."""
    from cleanmap_train.scoring.runner import score_dataset
    from cleanmap_train.scoring.settings import ScoringConfig

    class Constant:
        config = ScoringConfig(factors_set="clear_day", device="cpu")
        device = "cpu"

        def score_images(self, images):
            return [{"factors": {"visibility": 5}} for _ in images]

    d = tmp_path / "imgs"
    d.mkdir()
    Image.new("RGB", (8, 8)).save(d / "ok.png")
    (d / "loop.png").symlink_to(d / "loop.png")
    summary = score_dataset(Constant(), d, tmp_path / "s.jsonl", progress=False)
    rows = [json.loads(x) for x in (tmp_path / "s.jsonl").read_text().splitlines()]
    assert summary.scored == 1 and summary.errors == 1
    assert [r["id"] for r in rows] == ["loop.png", "ok.png"] and "leads to no file" in rows[0]["error"]


def test_bytes_source_keeps_working():
    b = io.BytesIO()
    Image.new("L", (10, 6), 77).save(b, "PNG")
    assert np.asarray(load_image(b.getvalue())).tolist()[0][0] == [77, 77, 77]


def test_a_folder_link_out_of_the_folder_is_refused_like_a_file_list_entry(tmp_path):
    d = tmp_path / "imgs"
    (d / "sub").mkdir(parents=True)
    Image.new("RGB", (8, 8)).save(d / "ok.png")
    Image.new("RGB", (8, 8)).save(tmp_path / "b.png")
    (d / "sub" / "in.png").symlink_to(d / "ok.png")  # a link inside the folder is an image of it
    assert [i.id for i in open_inputs(d)] == ["ok.png", "sub/in.png"]
    (d / "sub" / "out.png").symlink_to(tmp_path / "b.png")
    with pytest.raises(InputError) as err:
        open_inputs(d)
    assert str(err.value) == (f"{d}: image 'sub/out.png' leads outside {d} (to {tmp_path / 'b.png'}); paths read "
                              "from a file must stay inside their root (a link out of the folder is not followed; "
                              "name its target in a file list)")
    lst = tmp_path / "files.txt"  # the way to score it: a file list naming the target
    lst.write_text(f"{tmp_path / 'b.png'}\n")
    assert [i.id for i in open_inputs(lst)] == [str(tmp_path / "b.png")]


def _gif(path=None, frames=3) -> bytes:
    ims = [Image.new("RGB", (8, 8), (40 * k, 90, 0)) for k in range(frames)]
    b = io.BytesIO()
    ims[0].save(b, "GIF", save_all=frames > 1, append_images=ims[1:])
    if path is not None:
        path.write_bytes(b.getvalue())
    return b.getvalue()


def test_an_animated_gif_is_refused_naming_it_on_every_path_and_a_still_one_is_read(tmp_path):
    import datasets

    d = tmp_path / "imgs"
    d.mkdir()
    _gif(d / "anim.gif")
    _gif(d / "still.gif", frames=1)
    refusal = "cannot read image: an animated GIF (more than one frame); give each frame as an image of its own"
    folder = open_inputs(d)  # the folder scan lists both (it skipped .gif before)
    assert [i.id for i in folder] == ["anim.gif", "still.gif"]
    assert folder.load(folder[1]).size == (8, 8)
    single = open_inputs(d / "anim.gif")  # one image, not "not a text file list"
    lst = tmp_path / "files.txt"
    lst.write_text("imgs/still.gif\nimgs/anim.gif\n")
    listed = open_inputs(lst)
    assert listed.load(listed[0]).size == (8, 8)
    for inputs, item in ((folder, folder[0]), (single, single[0]), (listed, listed[1])):
        with pytest.raises(UnreadableImage) as err:
            inputs.load(item)
        assert str(err.value) == f"{item.path}: {refusal}"
    ds = datasets.Dataset.from_dict({"id": ["a", "b"], "image": [{"bytes": _gif(), "path": None},
                                                                 {"bytes": _gif(frames=1), "path": None}]},
                                    features=datasets.Features({"id": datasets.Value("string"),
                                                                "image": datasets.Image()}))
    rows = open_inputs(ds)
    with pytest.raises(UnreadableImage) as err:
        rows.load(rows[0])
    assert str(err.value) == f"dataset row 0 (id 'a'): {refusal}"
    assert rows.load(rows[1]).size == (8, 8)


#: A lossless WebP of 38 bytes that decodes to 12000 x 12000 pixels (it peaked at 2.2 GB).
WEBP_BOMB = bytes.fromhex("524946461e000000574542505650384c110000002fdfeeb70b0750b21634a1ff8188e87f0000")


def test_a_webp_bomb_is_refused_before_it_is_decoded(tmp_path):
    path = tmp_path / "bomb.webp"
    path.write_bytes(WEBP_BOMB)
    with Image.open(path) as im:
        assert im.size == (12000, 12000)
    with pytest.raises(ImageDecodeError) as err:
        load_image(path)
    assert str(err.value) == (f"{path}: cannot read image: a 12000 x 12000 WebP has more than 48 million pixels "
                              "(it would decode to about 2.0 GB)")
    b = io.BytesIO()
    Image.new("RGB", (40, 30), (9, 90, 200)).save(b, "WEBP", lossless=True)
    assert load_image(b.getvalue()).getpixel((0, 0)) == (9, 90, 200)  # a WebP photo still reads
