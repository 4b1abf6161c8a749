"""What ``cleanmap score --images PATH`` reads: image folders, file lists, saved datasets.

:func:`open_inputs` enumerates the images with a stable ``id`` each, without decoding them:

* a folder: every image file below it (recursively, sorted); ``id`` = path relative to the folder;
  a link with an image suffix that leads to no file (a loop, a missing target) is listed too, and
  becomes an error row, so no image of the folder goes missing without a word; a link that leads
  out of the folder is refused, naming it, as in a file list (list its target in a file list);
* a file list (a text file, one image path per line, ``#`` comments and blank lines skipped,
  relative paths taken from the list's folder and refused, naming the line, if they lead out of
  it; absolute paths as written); ``id`` = the path as written;
* a dataset saved with ``datasets.Dataset.save_to_disk`` (or a ``datasets.Dataset``); ``id`` =
  its ``id`` column, image from its ``image`` column; a row that holds only an image path reads
  it from inside the dataset's folder (an absolute path only with ``allow_absolute_paths``,
  ``--allow-absolute-paths``), else it is an error row naming the row, the file unopened;
* a single image file; ``id`` = its file name.

:meth:`ImageInputs.load` decodes one image; an unreadable one raises :class:`UnreadableImage`
naming the file or dataset row, which the runner turns into an error row. A ``.gif`` is an image
like the others: a still one is scored, an animated one (as an animated PNG or WebP) is an error
row naming it, on every path (folder, file list, single file, dataset row).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from PIL import Image

from ..data.images import ImageDecodeError, dataset_folder, load_image
from ..paths import PathOutsideRoot, inside, read_regular_text, refuse_links_out

IMAGE_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff", ".gif"})
#: Files that mark a ``save_to_disk`` dataset folder.
DATASET_MARKERS = ("dataset_info.json", "state.json")


class InputError(ValueError):
    """The input PATH itself is wrong (missing, empty, a malformed list or dataset)."""


class UnreadableImage(ImageDecodeError):
    """One image cannot be decoded; the message names the file or dataset row."""


@dataclass(frozen=True)
class InputItem:
    """One image to score: its ``id`` and where it comes from (a file or a dataset row)."""

    id: str
    path: Path | None = None
    row: int | None = None


def _decode(source, where: str, **kwargs) -> Image.Image:
    try:
        return load_image(source, where, **kwargs)
    except ImageDecodeError as e:
        raise UnreadableImage(str(e)) from None


class ImageInputs:
    """An ordered, indexable collection of :class:`InputItem` that can decode each one."""

    def __init__(self, items: list[InputItem], source: str, dataset=None, *, root: Path | None = None,
                 allow_absolute: bool = False):
        seen: dict[str, int] = {}
        for i, item in enumerate(items):
            if item.id in seen:
                raise InputError(f"{source}: id {item.id!r} appears twice (entries {seen[item.id] + 1} and {i + 1})")
            seen[item.id] = i
        self.items = items
        self.source = source
        self._dataset = dataset
        #: the folder a dataset's bare image paths must lie inside (None: a dataset built in memory)
        self.root = root
        self.allow_absolute = allow_absolute

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> InputItem:
        return self.items[i]

    def __iter__(self):
        return iter(self.items)

    def load(self, item: InputItem) -> Image.Image:
        """Decode one image as RGB; raises :class:`UnreadableImage` naming the file or row."""
        if item.path is not None:
            if item.path.is_symlink() and not item.path.is_file():
                raise UnreadableImage(f"{item.path}: a symbolic link that leads to no file (a loop or a missing target)")
            if not item.path.is_file():
                raise UnreadableImage(f"{item.path}: no such image file")
            return _decode(item.path, str(item.path))
        where = f"{self.source} row {item.row} (id {item.id!r})"
        value = self._dataset[item.row]["image"]
        if isinstance(value, Image.Image):
            return value.convert("RGB")
        if isinstance(value, dict) and value.get("bytes") is not None:
            return _decode(value["bytes"], where)
        if isinstance(value, dict) and value.get("path"):
            return _decode(value, where, root=self.root, allow_absolute=self.allow_absolute)
        raise UnreadableImage(f"{where}: no image data in column 'image' (got {type(value).__name__})")


def _from_dataset(ds, source: str, allow_absolute: bool) -> ImageInputs:
    import datasets

    for column in ("id", "image"):
        if column not in ds.column_names:
            raise InputError(f"{source}: dataset has no {column!r} column (columns: {', '.join(ds.column_names)})")
    ids = ds.select_columns(["id"])["id"]
    for i, v in enumerate(ids):
        if v is None or str(v) == "":
            raise InputError(f"{source}: row {i} has an empty id")
    if isinstance(ds.features["image"], datasets.Image):  # decode ourselves to report bad rows
        ds = ds.cast_column("image", datasets.Image(decode=False))
    return ImageInputs([InputItem(str(v), row=i) for i, v in enumerate(ids)], source, dataset=ds,
                       root=dataset_folder(ds), allow_absolute=allow_absolute)


def _from_folder(root: Path) -> ImageInputs:
    files = sorted(p for p in root.rglob("*")
                   if (p.is_file() or p.is_symlink()) and p.suffix.lower() in IMAGE_EXTENSIONS
                   and not any(part.startswith(".") for part in p.relative_to(root).parts))
    if not files:
        raise InputError(f"{root}: no image files ({', '.join(sorted(IMAGE_EXTENSIONS))}) in this folder")
    try:  # a link that leads to no file becomes an error row
        refuse_links_out(root, files)
    except PathOutsideRoot as e:
        raise InputError(f"{root}: {e} (a link out of the folder is not followed; name its target "
                         "in a file list)") from None
    return ImageInputs([InputItem(p.relative_to(root).as_posix(), path=p) for p in files], str(root))


def _from_list(list_file: Path) -> ImageInputs:
    try:
        lines = read_regular_text(list_file, what="file list").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{list_file}: not a text file list of image paths (nor an image we can name)") from None
    except OSError as e:  # a FIFO or a device: refused, never waited on
        raise InputError(str(e)) from None
    items = []
    for n, line in enumerate(lines, 1):
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        try:
            inside(list_file.parent, entry, what="image", allow_absolute=True)
        except PathOutsideRoot as e:
            raise InputError(f"{list_file} line {n}: {e}") from None
        p = Path(entry)
        items.append(InputItem(entry, path=p if p.is_absolute() else list_file.parent / p))
    if not items:
        raise InputError(f"{list_file}: the file list names no images")
    return ImageInputs(items, str(list_file))


def open_inputs(source, *, allow_absolute_paths: bool = False) -> ImageInputs:
    """Enumerate the images of ``source`` (a path, a ``datasets.Dataset``, or a list of paths).

    ``allow_absolute_paths``: a saved dataset's rows may name images by absolute path (default:
    a bare path must lie inside the dataset's folder)."""
    if isinstance(source, ImageInputs):
        return source
    if hasattr(source, "column_names") and hasattr(source, "select_columns"):
        return _from_dataset(source, "dataset", allow_absolute_paths)
    if isinstance(source, (list, tuple)):
        items = [InputItem(str(p), path=Path(p)) for p in source]
        if not items:
            raise InputError("no images given")
        return ImageInputs(items, "image list")
    path = Path(source)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "dataset_dict.json").is_file():
            raise InputError(f"{path}: a DatasetDict; pass one split's folder (e.g. {path / 'train'})")
        if all((path / m).is_file() for m in DATASET_MARKERS):
            import datasets

            try:
                ds = datasets.load_from_disk(str(path))
            except Exception as e:  # corrupt arrow files or state
                raise InputError(f"{path}: cannot load the saved dataset: {e}") from None
            return _from_dataset(ds, str(path), allow_absolute_paths)
        return _from_folder(path)
    if path.suffix.lower() in IMAGE_EXTENSIONS:
        return ImageInputs([InputItem(path.name, path=path)], str(path))
    return _from_list(path)
