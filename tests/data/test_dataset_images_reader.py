"""One reader of a dataset's images (``DatasetImages``) for every command: the training readers,
the feature cache's keys and lane questions apply the saved-dataset path rule that ``cleanmap data
validate`` applies, and open only regular files (a FIFO or a device is refused, never waited on)."""

from __future__ import annotations

import os

import datasets
import pytest
import torch
from data_helpers import bare_dataset
from PIL import Image

from cleanmap_train.data.images import DatasetImages, ImageDecodeError, load_image
from cleanmap_train.paths import NotARegularFile, PathOutsideRoot, open_regular, read_regular


@pytest.fixture()
def bare(tmp_path):
    """``tmp/ds``: row 0 names ``tmp/outside.png`` by absolute path, row 1 by ``../outside.png``,
    row 2 ``inside.png`` (green, in the dataset's folder); the working directory holds a red
    ``inside.png`` of its own."""
    Image.new("RGB", (8, 6), (200, 10, 10)).save(tmp_path / "outside.png")
    ds_dir = bare_dataset(tmp_path / "ds", [str(tmp_path / "outside.png"), "../outside.png", "inside.png"], visibility=5)
    Image.new("RGB", (8, 6), (10, 200, 10)).save(ds_dir / "inside.png")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    Image.new("RGB", (8, 6), (200, 10, 10)).save(cwd / "inside.png")
    return datasets.load_from_disk(str(ds_dir)), ds_dir, cwd


def test_dataset_images_refuse_paths_out_of_the_folder_for_decoding_and_hashing(bare, monkeypatch):
    ds, ds_dir, cwd = bare
    monkeypatch.chdir(cwd)
    images = DatasetImages(ds, str(ds_dir))
    for read in (images.load, images.encoded):
        with pytest.raises(ImageDecodeError, match=r"row 0: image '.*outside.png' is an absolute path; give it "
                                                   r"relative to .* \(or pass --allow-absolute-paths\)"):
            read(0)
        with pytest.raises(ImageDecodeError, match=r"row 1: image '../outside.png' leads outside"):
            read(1)
    # a relative path is taken from the dataset's folder, not from the working directory
    assert images.load(2).getpixel((0, 0)) == (10, 200, 10)
    assert images.encoded(2) == (ds_dir / "inside.png").read_bytes()
    allowed = DatasetImages(ds, str(ds_dir), allow_absolute=True)
    assert allowed.load(0).getpixel((0, 0)) == (200, 10, 10)
    with pytest.raises(ImageDecodeError, match="leads outside"):
        allowed.encoded(1)


def test_training_readers_and_the_feature_cache_apply_the_rule(bare, monkeypatch):
    from cleanmap_train.train.feature_cache import FeatureCache, extract_features
    from cleanmap_train.train.pretrain import decode_images
    from cleanmap_train.train.samples import TaskExampleDataset, build_examples

    ds, ds_dir, cwd = bare
    monkeypatch.chdir(cwd)
    transform = lambda im: torch.tensor(im.getpixel((0, 0)), dtype=torch.float32)  # noqa: E731
    examples = build_examples(ds, ("visibility",), "ds")
    samples = TaskExampleDataset(ds, examples, transform, "ds")
    with pytest.raises(ImageDecodeError, match="ds row 0 .*is an absolute path"):
        samples[0]
    assert samples[2]["pixel_values"].tolist() == [10.0, 200.0, 10.0]
    allowed = TaskExampleDataset(ds, examples, transform, "ds", allow_absolute=True)
    assert allowed[0]["pixel_values"].tolist() == [200.0, 10.0, 10.0]
    with pytest.raises(ImageDecodeError, match="ds row 1: image '../outside.png' leads outside"):
        decode_images(ds, transform, "ds", allow_absolute=True)

    class OneProcess:
        process_index, num_processes, is_main_process = 0, 1, True

    with pytest.raises(ImageDecodeError, match="ds row 0: image .* is an absolute path"):
        extract_features(None, ds, FeatureCache(cwd / "cache", "f"), False, OneProcess(), "ds")


def test_the_feature_cache_key_of_a_device_is_refused_not_read(tmp_path):
    from cleanmap_train.train.feature_cache import FeatureCache, extract_features

    ds_dir = bare_dataset(tmp_path / "ds", ["/dev/zero"], visibility=5)

    class OneProcess:
        process_index, num_processes, is_main_process = 0, 1, True

    with pytest.raises(ImageDecodeError, match=r"ds row 0: cannot read image: /dev/zero: image is a device, "
                                               r"not a regular file"):
        extract_features(None, datasets.load_from_disk(str(ds_dir)), FeatureCache(tmp_path / "c", "f"), False,
                         OneProcess(), "ds", allow_absolute=True)


def test_lane_questions_read_images_under_the_rule(bare, monkeypatch):
    from cleanmap_train.scoring.questions import QuestionAnswers, answer_dataset

    ds, ds_dir, cwd = bare
    monkeypatch.chdir(cwd)

    class Questions:
        class scorer:  # noqa: N801 - stands for the scorer's transform
            image_transform = staticmethod(lambda im: torch.tensor(im.getpixel((0, 0)), dtype=torch.float32))

        def answer_pixel_values(self, pv):
            return QuestionAnswers({}, {"red": ["yes" if v[0] > 100 else "no" for v in pv]})

    with pytest.raises(ImageDecodeError, match=r"row 0 \(id 'r0'\): image .* is an absolute path"):
        answer_dataset(Questions(), ds)
    assert answer_dataset(Questions(), ds, rows=[2]) == {"r2": {"red": "no"}}  # the folder's green image
    assert answer_dataset(Questions(), ds, rows=[0, 2], allow_absolute=True) == {"r0": {"red": "yes"},
                                                                                 "r2": {"red": "no"}}


def test_eval_lane_questions_takes_the_flag():
    from cleanmap_train.cli import build_parser

    args = build_parser("eval").parse_args(["eval", "lane-questions", "--model", "m", "--data", "d", "--out", "o",
                                            "--allow-absolute-paths"])
    assert args.allow_absolute_paths is True


def test_the_regular_file_reader_refuses_fifos_devices_and_links_out(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)  # nobody writes to it: opening it for reading would block forever
    with pytest.raises(NotARegularFile, match=r"pipe: image is a FIFO \(named pipe\), not a regular file"):
        open_regular(fifo, what="image")
    with pytest.raises(ImageDecodeError, match="pipe: cannot read image: .*is a FIFO"):
        load_image(str(fifo))
    with pytest.raises(NotARegularFile, match="/dev/zero: file is a device, not a regular file"):
        read_regular("/dev/zero")
    with pytest.raises(NotARegularFile, match="is a folder"):
        read_regular(tmp_path)
    (tmp_path / "root").mkdir()
    (tmp_path / "secret").write_bytes(b"secret")
    (tmp_path / "root" / "link").symlink_to(tmp_path / "secret")
    with pytest.raises(PathOutsideRoot, match="leads outside"):
        read_regular(tmp_path / "root" / "link", root=tmp_path / "root")
    assert read_regular(tmp_path / "root" / "link", root=tmp_path) == b"secret"
    from cleanmap_train.paths import FileTooLarge

    with pytest.raises(FileTooLarge, match="secret: file of 6 bytes is larger than the 5 bytes read"):
        read_regular(tmp_path / "secret", max_bytes=5)


@pytest.fixture()
def no_hang():
    """Fails the test (instead of hanging the suite) if a read blocks on a FIFO for 20 s."""
    import signal

    def timeout(signum, frame):
        raise AssertionError("blocked on a FIFO")

    old = signal.signal(signal.SIGALRM, timeout)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def test_a_dataset_row_naming_a_fifo_is_refused_by_score_and_validate(tmp_path, no_hang):
    from cleanmap_train.data.schema import validate_dataset
    from cleanmap_train.scoring.inputs import UnreadableImage, open_inputs

    ds_dir = bare_dataset(tmp_path / "ds", ["pipe.png"], visibility=5)
    os.mkfifo(ds_dir / "pipe.png")  # nobody writes to it
    inputs = open_inputs(ds_dir)
    with pytest.raises(UnreadableImage, match=r"row 0 \(id 'r0'\): cannot read image: .*pipe.png: image is a FIFO"):
        inputs.load(inputs[0])
    problems = validate_dataset(datasets.load_from_disk(str(ds_dir)))
    assert len(problems) == 1 and "is a FIFO (named pipe), not a regular file" in problems[0]


def test_a_fifo_lines_file_is_refused_by_import_culane(tmp_path, no_hang):
    from cleanmap_train.data.lane_importers import LaneLabelError, read_culane_lines

    os.mkfifo(tmp_path / "00000.lines.txt")
    with pytest.raises(LaneLabelError, match=r"00000.lines.txt: text file is a FIFO \(named pipe\), not a regular file"):
        read_culane_lines(tmp_path / "00000.lines.txt")


def test_score_images_naming_a_fifo_is_refused(tmp_path, no_hang):
    from cleanmap_train.scoring.inputs import InputError, open_inputs

    os.mkfifo(tmp_path / "list.txt")
    with pytest.raises(InputError, match=r"list.txt: file list is a FIFO \(named pipe\), not a regular file"):
        open_inputs(tmp_path / "list.txt")
