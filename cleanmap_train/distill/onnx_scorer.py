"""The student run by ONNX Runtime, registered for ``model_type: cleanmap_student_onnx``.

The network (tower, heads) runs in ``onnxruntime.InferenceSession`` (https://onnxruntime.ai/docs/api/python/);
images are prepared with PIL and numpy exactly as the student's timm eval transform does (resize
with the tower's interpolation, centre crop, /255, mean/std normalisation), so no PyTorch runs per
image. The rows come from the same :func:`cleanmap_train.scoring.rows.score_rows` as the PyTorch
student's (docs/method.md, "Answer scoring from logits" to "GCS and DPCS"): softmax of the stored
logits in float64, C_L = sigmoid(clear logit), the degradation head flipped back to its prompt's
scale. :func:`load_onnx_scorer` is the loader of ``model_type: cleanmap_student_onnx``, declared as
an entry point of the ``cleanmap_train.scorers`` group in ``pyproject.toml`` (see
:mod:`cleanmap_train.scoring.loaders`).

The directory's ``config.json`` is untrusted input (:func:`read_onnx_config`): its model file must
lie inside the directory (``onnx.file`` absolute or with ``../`` is refused, as the MLLM loader
refuses its weight files), its preprocessing must be a 3-channel square input of at most
:data:`MAX_INPUT_SIDE` px with three finite means and positive stds, and every refusal (of the
config, or of the model file by onnxruntime) is one :class:`~cleanmap_train.config.ConfigError` line
naming the file. The graph itself is bounded too: the sessions on the CPU allocate from one arena
of at most :data:`ARENA_MAX_BYTES` (onnxruntime's shared CPU allocator, ``OrtArenaCfg.max_mem``),
so a tampered graph that makes a huge tensor (a ``ConstantOfShape`` of 40000 x 40000) fails in
one line instead of taking the machine's memory.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image

from ..config import ConfigError, read_json
from ..paths import PathOutsideRoot, inside
from ..scoring.rows import BatchedRows
from ..scoring.settings import ScoringConfig
from .stored import answer_probs_from_stored

ONNX_MODEL_TYPE = "cleanmap_student_onnx"
CONFIG_NAME = "config.json"
_RESAMPLE = {"bicubic": Image.Resampling.BICUBIC, "bilinear": Image.Resampling.BILINEAR,
             "nearest": Image.Resampling.NEAREST, "lanczos": Image.Resampling.LANCZOS}
#: The largest input side an ONNX student may ask for (the students export at 64 to 448 px; a
#: tampered [3, 40000, 40000] would make every image a 19 GB float32 batch).
MAX_INPUT_SIDE = 1024
#: The smallest (the MLLM's vision.image_size rule).
MIN_INPUT_SIDE = 8


#: The most memory the CPU sessions of this process allocate (weights, activations, outputs): the
#: students need a few hundred MB for a batch of 32 at 448 px.
ARENA_MAX_BYTES = 4 * 2**30
_ARENA_REGISTERED = False


def _capped_cpu_arena(ort) -> bool:
    """Register the process's shared CPU arena of :data:`ARENA_MAX_BYTES` once; False where this
    onnxruntime cannot (the session then uses its own, unbounded, arena)."""
    global _ARENA_REGISTERED
    if not _ARENA_REGISTERED:
        try:
            info = ort.OrtMemoryInfo("Cpu", ort.OrtAllocatorType.ORT_ARENA_ALLOCATOR, 0, ort.OrtMemType.DEFAULT)
            ort.create_and_register_allocator(info, ort.OrtArenaCfg(ARENA_MAX_BYTES, -1, -1, -1))
        except (AttributeError, RuntimeError, TypeError):  # an onnxruntime without the shared allocator API
            return False
        _ARENA_REGISTERED = True
    return True


def _numbers(value, n: int) -> bool:
    return (isinstance(value, list) and len(value) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value))


def read_onnx_config(directory: str | Path) -> tuple[dict, Path]:
    """``(config, model file)`` of an ONNX student directory, checked; :class:`ConfigError` with one
    line naming ``config.json`` and the key for anything missing, malformed or out of bounds."""
    d = Path(directory)
    path = d / CONFIG_NAME
    if not path.is_file():
        raise ConfigError(f"{d}: not an ONNX student directory (no {CONFIG_NAME})")
    data = read_json(path, ConfigError)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object, got {type(data).__name__}")
    if data.get("model_type") != ONNX_MODEL_TYPE:
        raise ConfigError(f"{path}: model_type is {data.get('model_type')!r}, expected {ONNX_MODEL_TYPE!r}")
    keys = data.get("factor_keys")
    if not isinstance(keys, list) or not keys or not all(isinstance(k, str) for k in keys):
        raise ConfigError(f"{path}: factor_keys must be a non-empty list of factor names, got {keys!r:.100}")
    onnx = data.get("onnx")
    if not isinstance(onnx, dict) or not isinstance(onnx.get("file"), str) or not onnx["file"]:
        raise ConfigError(f"{path}: onnx.file must name the model file (a path inside {d})")
    try:
        onnx_file = inside(d, onnx["file"], what="onnx.file")
    except PathOutsideRoot as e:
        raise ConfigError(f"{path}: {e}") from None
    pre = data.get("preprocess")
    if not isinstance(pre, dict):
        raise ConfigError(f"{path}: preprocess must be an object (input_size, mean, std, interpolation)")
    size = pre.get("input_size")
    if not (_numbers(size, 3) and all(isinstance(v, int) for v in size) and size[0] == 3 and size[1] == size[2]):
        raise ConfigError(f"{path}: preprocess.input_size must be [3, S, S] (3 channels, a square side S), "
                          f"got {size!r:.100}")
    if not MIN_INPUT_SIDE <= size[2] <= MAX_INPUT_SIDE:
        raise ConfigError(f"{path}: preprocess.input_size side {size[2]} is outside {MIN_INPUT_SIDE}.."
                          f"{MAX_INPUT_SIDE} px")
    for key in ("mean", "std"):
        if not _numbers(pre.get(key), 3):
            raise ConfigError(f"{path}: preprocess.{key} must be three finite numbers, got {pre.get(key)!r:.100}")
    if min(pre["std"]) <= 0:
        raise ConfigError(f"{path}: preprocess.std must be positive, got {pre['std']}")
    return data, onnx_file


class NumpyImageTransform:
    """PIL image -> float32 (3, S, S), as timm's eval transform with ``crop_pct`` 1 (``squash``:
    resize both edges to S; ``center``: shorter edge to S, centre crop), then /255 and mean/std."""

    def __init__(self, preprocess: dict, source: str = "config.json"):
        self.size = int(preprocess["input_size"][-1])
        self.crop_mode = preprocess.get("crop_mode", "squash")
        if self.crop_mode not in ("squash", "center"):
            raise ConfigError(f"{source}: crop_mode {self.crop_mode!r} has no numpy transform (squash or center)")
        interp = preprocess.get("interpolation", "bicubic")
        if interp not in _RESAMPLE:
            raise ConfigError(f"{source}: interpolation {interp!r} is not one of {sorted(_RESAMPLE)}")
        self.resample = _RESAMPLE[interp]
        self.mean = np.asarray(preprocess["mean"], np.float32).reshape(3, 1, 1)
        self.std = np.asarray(preprocess["std"], np.float32).reshape(3, 1, 1)

    def __call__(self, image: Image.Image) -> np.ndarray:
        if not isinstance(image, Image.Image):
            raise TypeError(f"image transform expects a PIL.Image, got {type(image).__name__}")
        im, s = image.convert("RGB"), self.size
        if self.crop_mode == "squash":
            im = im.resize((s, s), self.resample)
        else:  # torchvision Resize(int) then CenterCrop
            w, h = im.size
            nw, nh = (s, int(s * h / w)) if w <= h else (int(s * w / h), s)
            im = im.resize((nw, nh), self.resample)
            left, top = int(round((nw - s) / 2.0)), int(round((nh - s) / 2.0))
            im = im.crop((left, top, left + s, top + s))
        x = np.asarray(im, dtype=np.float32).transpose(2, 0, 1) / np.float32(255)
        return (x - self.mean) / self.std


def _softmax64(logits: np.ndarray) -> np.ndarray:
    z = logits.astype(np.float64)
    z = np.exp(z - z.max(axis=-1, keepdims=True))
    return z / z.sum(axis=-1, keepdims=True)


class OnnxStudentScorer(BatchedRows):
    """Scores road images with an exported ONNX student (``cleanmap export --format onnx``).

    Args:
        directory: the export (``config.json`` with ``model_type: cleanmap_student_onnx``, the .onnx file).
        config: the :class:`ScoringConfig` (default: the directory's); its factors must have heads.
        threads: intra-op threads of the session (0: onnxruntime's default).
        device: ``cuda``/``cuda:N`` runs on onnxruntime's CUDA provider when this onnxruntime has
            it, anything else on the CPU provider; ``self.device`` names the provider used.
    """

    def __init__(self, directory: str | Path, config: ScoringConfig | None = None, threads: int = 0,
                 device=None):
        import onnxruntime as ort

        d = Path(directory)
        path = d / CONFIG_NAME
        data, onnx_file = read_onnx_config(d)
        self.transform = NumpyImageTransform(data["preprocess"], str(path))
        self.config = config or ScoringConfig.for_directory(d)
        self.head_keys = tuple(data["factor_keys"])
        missing = [k for k in self.config.factor_keys if k not in self.head_keys]
        if missing:
            raise ConfigError(f"the scoring config asks for factor(s) {missing} but {path} has heads only for "
                             f"{list(self.head_keys)}; score with a factors_set the student covers")
        if not onnx_file.is_file():
            raise ConfigError(f"{onnx_file}: the ONNX model named in {path} is missing (or not a regular file)")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
        providers = ["CPUExecutionProvider"]
        if str(device or "").startswith("cuda") and "CUDAExecutionProvider" in ort.get_available_providers():
            providers.insert(0, "CUDAExecutionProvider")
        elif _capped_cpu_arena(ort):  # the CPU's memory bounded (see the module docstring)
            opts.add_session_config_entry("session.use_env_allocators", "1")
        try:
            self.session = ort.InferenceSession(str(onnx_file), opts, providers=providers)
        except Exception as e:  # noqa: BLE001 - onnxruntime raises its own types (Fail, InvalidGraph, ...)
            reason = " ".join(str(e).split())
            raise ConfigError(f"{onnx_file}: onnxruntime cannot load the model named in {path} "
                              f"({reason[:300]}{'...' if len(reason) > 300 else ''})") from None
        self.onnx_file = onnx_file
        self.directory, self.requested_device = d, device
        self.device = self.session.get_providers()[0]

    def with_threads(self, threads: int) -> OnnxStudentScorer:
        """The same directory and config opened again with ``threads`` intra-op threads (a pool of
        scorers on one machine, each with its share of the cores)."""
        return OnnxStudentScorer(self.directory, self.config, threads=threads, device=self.requested_device)

    @property
    def image_transform(self) -> NumpyImageTransform:
        """PIL image -> float32 (3, S, S) (picklable: the score runner's DataLoader workers apply it)."""
        return self.transform

    def pixel_values(self, images: list) -> np.ndarray:
        """PIL images -> (B, 3, S, S) float32."""
        return np.stack([self.transform(im) for im in images])

    def stored_distributions(self, pixel_values) -> tuple[np.ndarray, np.ndarray]:
        """(B, 3, S, S) -> (P(stored value = i) (B, F, 11), C_L (B,)) as float64."""
        x = np.ascontiguousarray(np.asarray(pixel_values, dtype=np.float32))
        try:
            logits, clear = self.session.run(["score_logits", "clear_logit"], {"pixel_values": x})
        except Exception as e:  # noqa: BLE001 - onnxruntime raises its own types (Fail, RuntimeException, ...)
            reason = " ".join(str(e).split())
            raise ConfigError(f"{self.onnx_file}: onnxruntime could not run the model ({reason[:300]}"
                              f"{'...' if len(reason) > 300 else ''}); its sessions may use at most "
                              f"{ARENA_MAX_BYTES / 2**30:g} GiB") from None
        return _softmax64(logits), 1.0 / (1.0 + np.exp(-clear.astype(np.float64)))

    def distributions(self, pixel_values) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """``({factor key: (B, 11) P(answer = i)}, (B,) C_L)``, as the PyTorch student returns them."""
        probs, c_l = self.stored_distributions(pixel_values)
        return answer_probs_from_stored(probs, self.head_keys, self.config.factor_keys), c_l

    def placed(self, pixel_values) -> np.ndarray:
        """A batch (numpy, or a CPU tensor from the score runner's DataLoader) as float32 numpy."""
        return np.asarray(pixel_values, dtype=np.float32)


def load_onnx_scorer(directory: Path, config: ScoringConfig | None = None, device=None) -> OnnxStudentScorer:
    """The scorer loader of ``model_type: cleanmap_student_onnx`` (``(directory, config, device)``)."""
    return OnnxStudentScorer(directory, config, device=device)
