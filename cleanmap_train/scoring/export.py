"""``export_checkpoint``: a training checkpoint -> a self-contained, verified model directory.

The exported directory holds ``config.json`` (with ``model_type``), safetensors weights of the
tower, projector and LLM (base + LoRA adapter, or the merged LLM with ``merge_lora``), the
tokenizer and ``scoring_config.json``; ``Scorer.from_pretrained(DIR)`` needs nothing else (a
pretrained tower / LLM that the checkpoint only referenced by path is copied in).

Merging uses peft's ``merge_and_unload`` and is refused on a quantized base (merging into
quantized weights would round them). After writing, a fixed probe batch is scored with the
original checkpoint and with the export, both in float32; any answer probability or C_L that
differs by more than the tolerance (1e-4) fails the export and nothing is left at ``out``. The
directory is written beside ``out`` first (``OUT.export-tmp``) and moved into place only after the
check passes. Until then it holds the marker :data:`UNVERIFIED_NAME`, and :func:`load_scorer`
refuses a directory that holds it, so the leftover of a killed export cannot be scored as a model.

A model type other than the MLLM whose ``save_pretrained`` directory is already self-contained
(the distilled student, ``cleanmap_student``) is copied as it is, with the scoring config, and
checked the same way; one with a LoRA adapter of its own (the hf_vlm family) writes itself, merged
with ``merge_lora``, its base copied in (:func:`_export_copy`).

Every export holds a model card, ``README.md`` (:mod:`cleanmap_train.scoring.model_card`), made
from the files of the training run the checkpoint came from and the parity figures of the export;
``export_info.json`` records that run (``run``).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from safetensors import SafetensorError

from .. import atomic
from ..config import to_dict
from ..model.llm import is_quantized
from ..plugins import entry_points
from .loaders import CONFIG_NAME, MLLM_MODEL_TYPE, UNVERIFIED_NAME, load_scorer, open_mllm, read_model_config
from .model_card import write_model_card
from .scorer import Scorer
from .settings import ScoringConfig

EXPORT_INFO_NAME = "export_info.json"
#: Entry point group of the ONNX exporters, by ``model_type``: ``(src, tmp, config, *, quantize,
#: tolerance, probe[, opset]) -> report fields`` (``onnx``, ``parity``, ``variants``).
ONNX_EXPORTERS = "cleanmap_train.onnx_exporters"
PARITY_TOLERANCE = 1e-4
PROBE_SEED = 0


class ExportError(ValueError):
    """The checkpoint cannot be exported as asked (missing, quantized base with merge, ...)."""


class ExportParityError(ExportError):
    """The exported model's distributions differ from the checkpoint's beyond the tolerance."""


def probe_images(n: int = 2, seed: int = PROBE_SEED) -> list[Image.Image]:
    """A fixed, synthetic probe batch: road-like frames (grey road, lane stripes, noise), 160x120.

    Deterministic for a seed; used only to compare two models, never as a result.
    """
    rng = np.random.default_rng(seed)
    images = []
    for i in range(n):
        h, w = 120, 160
        img = np.zeros((h, w, 3), dtype=np.float64)
        img[: h // 3] = rng.uniform(120, 230, size=3)  # sky
        img[h // 3:] = rng.uniform(40, 120)  # road
        for x0 in (w // 4, w // 2, 3 * w // 4):
            xs = (x0 + (np.arange(h // 3, h) - h // 3) * (x0 - w / 2) / h).astype(int)
            for y, x in zip(range(h // 3, h), xs, strict=True):
                if (y // 8 + i) % 2 == 0 or x0 == w // 4:
                    img[y, max(x - 1, 0):x + 2] = 235
        img += rng.normal(0, 6 + 8 * i, size=img.shape)
        images.append(Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)))
    return images


def resolve_checkpoint(path: str | Path) -> Path:
    """``RUN/checkpoint-N`` (model under ``model/``), ``RUN/final`` or a model directory -> the model dir."""
    p = Path(path)
    if not p.exists():
        raise ExportError(f"{p}: no such checkpoint")
    for cand in (p, p / "model"):
        if (cand / CONFIG_NAME).is_file():
            return cand
    raise ExportError(f"{p}: no {CONFIG_NAME} here or in {p / 'model'}; not a checkpoint or model directory")


def _check_self_contained(directory: Path, needs_tokenizer: bool = True) -> list[str]:
    """Weight files of the export; raises if any is not safetensors or the config lacks model_type."""
    read_model_config(directory)
    files = [p for p in directory.rglob("*") if p.is_file()]
    pickled = [str(p.relative_to(directory)) for p in files if p.suffix in (".bin", ".pt", ".pth", ".ckpt")]
    if pickled:
        raise ExportError(f"{directory}: export holds non-safetensors weights {pickled}")
    if needs_tokenizer and not (directory / "tokenizer").is_dir():
        raise ExportError(f"{directory}: export has no tokenizer/")
    return sorted(str(p.relative_to(directory)) for p in files if p.suffix == ".safetensors")


def _probe_distributions(scorer: Scorer, images) -> tuple[dict, np.ndarray]:
    return scorer.distributions(scorer.pixel_values(images))


def _write_and_verify(src: Path, out: Path, write, reference, parity_cfg: ScoringConfig, images, tolerance: float,
                      device, report: dict, needs_tokenizer: bool = True) -> dict:
    """Write the export with ``write(tmp)`` beside ``out``, open it the way users open it, score the
    probe batch in float32 and compare with ``reference``; move it to ``out`` only if it passes."""
    tmp = _fresh_tmp(out)
    try:
        try:
            write(tmp)
        except (RuntimeError, ValueError, SafetensorError) as e:  # a writer's refusal (safetensors, transformers)
            if atomic.write_failure_cause(e) is not None:
                raise  # a full disk: the CLI's one line for every output
            text = " ".join(str(e).split()) or type(e).__name__
            raise ExportError(f"{out}: cannot write the export of {src}: {text[:300]}; nothing was written") from None
        report["weights"] = _check_self_contained(tmp, needs_tokenizer=needs_tokenizer)
        exported = _probe_distributions(load_scorer(tmp, parity_cfg, device=device, unverified_export=True), images)
        deltas = {k: float(np.abs(exported[0][k] - reference[0][k]).max()) for k in reference[0]}
        delta_c_l = float(np.abs(exported[1] - reference[1]).max())
        max_p = max(deltas.values())
        report["parity"] = {"probe": f"{len(images)} synthetic road-like images (probe_images, seed {PROBE_SEED})",
                            "dtype": "float32", "tolerance": tolerance, "max_abs_delta_p": max_p,
                            "max_abs_delta_c_l": delta_c_l, "per_factor": deltas,
                            "passed": max(max_p, delta_c_l) <= tolerance}
        if not report["parity"]["passed"]:
            raise ExportParityError(f"export of {src} differs from the checkpoint on the probe batch: "
                                    f"max |delta p| = {max_p:.3g}, |delta C_L| = {delta_c_l:.3g} "
                                    f"> {tolerance:g}; nothing was written to {out}")
        _commit(tmp, out, src, report)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def check_out(checkpoint: Path, src: Path, out: Path, overwrite: bool) -> None:
    """Refuse an ``out`` that the export would destroy before it is done: the checkpoint itself, a
    folder inside it or one that holds it (``overwrite`` replaces ``out`` whole), and, with
    ``overwrite``, a non-empty folder that is no earlier export (no :data:`EXPORT_INFO_NAME`: a run
    directory, a home folder)."""
    target = out.resolve()
    for given in dict.fromkeys((checkpoint, src)):
        where = given.resolve()
        if target == where or target.is_relative_to(where) or where.is_relative_to(target):
            rel = "is" if target == where else "lies inside" if target.is_relative_to(where) else "holds"
            raise ExportError(f"{out}: {rel} the checkpoint {given}; export to another folder")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not overwrite:
            raise ExportError(f"{out}: exists and is not empty (pass overwrite / --force to replace it)")
        if not (out / EXPORT_INFO_NAME).is_file():
            raise ExportError(f"{out}: --force replaces an earlier export (with {EXPORT_INFO_NAME}); this "
                              f"{'folder' if out.is_dir() else 'file'} is not one: export to another folder")


def export_checkpoint(checkpoint: str | Path, out: str | Path, *, merge_lora: bool = False,
                      scoring_config: ScoringConfig | None = None, overwrite: bool = False,
                      tolerance: float = PARITY_TOLERANCE, device: str | None = None,
                      format: str = "safetensors", opset: int | None = None, quantize: str | None = None) -> dict:
    """Export ``checkpoint`` to ``out`` and verify parity on the probe batch.

    Args:
        checkpoint: ``RUN/checkpoint-N``, ``RUN/final`` or any model directory.
        out: the directory to create (must not exist unless ``overwrite``).
        merge_lora: merge LoRA into the LLM (peft ``merge_and_unload``); refused on a quantized base.
        scoring_config: stored as ``scoring_config.json``; default: the checkpoint's own, else defaults.
        tolerance: the largest allowed |delta p| on the probe batch (float32).
        device: where the parity check runs (default: the scoring config's device).
        format: ``safetensors`` (the model directory) or ``onnx`` (a distilled student only:
            :mod:`cleanmap_train.distill.onnx_export`, checked against PyTorch on real photos).
        opset: ONNX opset (default :data:`cleanmap_train.distill.onnx_export.DEFAULT_OPSET`).
        quantize: ``int8``: with ``onnx``, also write a static int8 (QDQ) copy and score with it.
    Returns:
        the report also written to ``export_info.json``.
    Raises:
        ExportError / ExportParityError; on failure nothing is left at ``out``.
    """
    if not tolerance >= 0:  # NaN too: every parity check would fail, each reported as a model's
        raise ExportError(f"tolerance must be >= 0, got {tolerance}")
    src = resolve_checkpoint(checkpoint)
    out = Path(out)
    check_out(Path(checkpoint), src, out, overwrite)
    config = scoring_config or ScoringConfig.for_directory(src)
    model_type = read_model_config(src)["model_type"]
    report = {"checkpoint": str(src), "out": str(out), "model_type": model_type, "merge_lora": merge_lora,
              "scoring_config": to_dict(config)}
    images = probe_images()
    if format not in ("safetensors", "onnx"):
        raise ExportError(f"format must be 'safetensors' or 'onnx', got {format!r}")
    if format == "onnx":
        return _export_onnx(src, out, model_type, config, merge_lora, tolerance, opset, quantize, images, report)
    if quantize is not None or opset is not None:
        raise ExportError("--quantize and --opset apply to --format onnx only")
    if model_type != MLLM_MODEL_TYPE:  # e.g. a distilled student (cleanmap_student)
        return _export_copy(src, out, model_type, config, merge_lora, tolerance, device, images, report)
    parity_cfg = dataclasses.replace(config, factors_set="all", weights={}, dtype="float32")

    model = open_mllm(src)
    if merge_lora and is_quantized(model.llm):
        raise ExportError(f"{src}: the base LLM is quantized; merging LoRA into quantized weights is refused "
                          "(export without --merge-lora)")
    if merge_lora and model.lora_merged:
        raise ExportError(f"{src}: the LLM has no LoRA adapter to merge (already merged)")

    # the reference: the checkpoint as it is, scored in float32. A float32 model is scored as
    # loaded; any other is scored from a second copy, so the export keeps its own dtypes.
    if all(p.dtype == torch.float32 for p in model.parameters()):
        reference = _probe_distributions(Scorer(model, parity_cfg, device=device), images)
    else:
        reference = _probe_distributions(Scorer(open_mllm(src), parity_cfg, device=device), images)

    def write(tmp: Path) -> None:
        if merge_lora:
            model.merge_lora()
        model.save_pretrained(tmp, include_base=True)
        config.save(tmp)

    return _write_and_verify(src, out, write, reference, parity_cfg, images, tolerance, device, report)


def _export_copy(src: Path, out: Path, model_type: str, config: ScoringConfig, merge_lora: bool,
                 tolerance: float, device, images, report: dict) -> dict:
    """Export another registered model type: open it with the loader registered for its
    ``model_type``; a model with a LoRA adapter of its own (``merge_lora`` and
    ``save_pretrained(dir, include_base=True)``, the hf_vlm family) writes itself, merged if asked,
    with its base weights copied in; any other (e.g. the distilled student, already self-contained)
    is copied as saved. The scoring config goes with it, and parity is checked on the probe batch
    (its own factor set, float32) as for the MLLM."""
    parity_cfg = dataclasses.replace(config, weights={}, dtype="float32")
    reference = _probe_distributions(load_scorer(src, parity_cfg, device=device), images)
    own = getattr(load_scorer(src, dataclasses.replace(config, dtype="auto"), device="cpu"), "model", None)  # own dtypes
    writes_itself = hasattr(own, "merge_lora") and hasattr(own, "save_pretrained")
    if merge_lora and not writes_itself:
        raise ExportError(f"{src}: model_type {model_type!r} has no LoRA adapter to merge (export without --merge-lora)")

    def write(tmp: Path) -> None:
        if writes_itself:
            if merge_lora:
                own.merge_lora()
            own.save_pretrained(tmp, include_base=True)
        else:
            shutil.copytree(src, tmp, ignore=shutil.ignore_patterns(EXPORT_INFO_NAME, UNVERIFIED_NAME),
                            dirs_exist_ok=True)
        config.save(tmp)

    return _write_and_verify(src, out, write, reference, parity_cfg, images, tolerance, device, report,
                             needs_tokenizer=False)


def _export_onnx(src: Path, out: Path, model_type: str, config: ScoringConfig, merge_lora: bool, tolerance: float,
                 opset, quantize, images, report: dict) -> dict:
    """A model directory -> ONNX by the exporter its package registers for its ``model_type``
    (entry point group :data:`ONNX_EXPORTERS`; the distilled student's is
    :func:`cleanmap_train.distill.onnx_export.export_student_onnx`), written beside ``out``,
    checked against PyTorch and moved into place only if it passes."""
    exporters = entry_points(ONNX_EXPORTERS)
    if model_type not in exporters:
        raise ExportError(f"{src}: --format onnx exports the model types {sorted(exporters) or 'of no installed package'} "
                          f"(entry points {ONNX_EXPORTERS!r}); this is {model_type!r}")
    if merge_lora:
        raise ExportError(f"{src}: a student has no LoRA adapter to merge (export without --merge-lora)")
    if quantize not in (None, "int8"):
        raise ExportError(f"quantize must be 'int8' or none, got {quantize!r}")
    export_onnx = exporters[model_type].load()

    tmp = _fresh_tmp(out)
    try:
        report.update(export_onnx(src, tmp, config, quantize=quantize, tolerance=tolerance, probe=images,
                                  **({"opset": opset} if opset else {})))
        par = report["parity"]
        if not par["passed"]:
            raise ExportParityError(f"ONNX export of {src} differs from the PyTorch student: max |delta p| = "
                                    f"{par['max_abs_delta_p']:.3g}, |delta C_L| = {par['max_abs_delta_c_l']:.3g} "
                                    f"> {tolerance:g}; nothing was written to {out}")
        report["weights"] = sorted(p.name for p in tmp.glob("*.onnx"))
        _commit(tmp, out, src, report)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def _fresh_tmp(out: Path) -> Path:
    """``OUT.export-tmp``, emptied (a killed export's leftover goes), holding only the marker
    :data:`UNVERIFIED_NAME` until :func:`_commit`."""
    tmp = out.with_name(out.name + ".export-tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    atomic.write_text(tmp / UNVERIFIED_NAME, "this export has not passed its parity check; it is not a model\n")
    return tmp


def _commit(tmp: Path, out: Path, src: Path, report: dict) -> None:
    """Finish an export: its model card and ``EXPORT_INFO_NAME`` into ``tmp``, the marker of an
    unverified export removed, then ``tmp`` -> ``out`` (a rename)."""
    report["run"] = write_model_card(tmp, src, report)["run"]
    atomic.write_json(tmp / EXPORT_INFO_NAME, report)
    (tmp / UNVERIFIED_NAME).unlink()
    atomic.fsync_dir(tmp)
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    atomic.fsync_dir(out.parent)
