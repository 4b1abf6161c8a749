"""``cleanmap export``: a training checkpoint -> a self-contained, parity-checked model directory
with its model card (``README.md``); ``--format onnx`` writes a distilled student for onnxruntime.

One export writes ``--out`` at a time: it holds the lock ``OUT.lock`` (:mod:`cleanmap_train.locks`)
while it writes, and a second one stops at once, naming the holder.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..factors import FACTOR_SETS


def register(sub) -> None:
    from ..confidence import VARIANTS
    from ..scoring.settings import VISIBILITY_ROUTES

    p = sub.add_parser(
        "export", help="export a checkpoint as a deployable model directory",
        description="Write a self-contained model directory (config, safetensors, tokenizer, scoring "
                    "config) from a checkpoint and check that it scores a probe batch like the checkpoint.")
    p.add_argument("--checkpoint", type=Path, required=True, help="RUN/checkpoint-N, RUN/final or a model directory")
    p.add_argument("--out", type=Path, required=True, help="directory to create")
    p.add_argument("--merge-lora", action="store_true", help="merge LoRA into the LLM (refused on a quantized base)")
    p.add_argument("--scoring-config", type=Path, default=None,
                   help="scoring_config.json to ship (default: the checkpoint's, else defaults)")
    p.add_argument("--factors-set", choices=tuple(FACTOR_SETS), default=None, help="stored factor set")
    p.add_argument("--variant", choices=VARIANTS, default=None, help="stored confidence variant")
    p.add_argument("--visibility-route", choices=VISIBILITY_ROUTES, default=None, help="stored visibility route")
    p.add_argument("--tolerance", type=float, default=None,
                   help="largest allowed |delta p| on the probe batch (float32; default 1e-4, "
                        "scoring.export.PARITY_TOLERANCE)")
    p.add_argument("--device", default=None, help="device of the parity check (default: auto)")
    p.add_argument("--format", choices=("safetensors", "onnx"), default="safetensors",
                   help="onnx: a distilled student as model.onnx for onnxruntime, checked against PyTorch on "
                        "the real fixture photos")
    p.add_argument("--opset", type=int, default=None, help="ONNX opset (default 17; --format onnx)")
    p.add_argument("--quantize", choices=("int8",), default=None,
                   help="also write a static int8 (QDQ) ONNX file calibrated on real photos and score with it "
                        "(parity reported)")
    p.add_argument("--force", "--overwrite", dest="force", action="store_true", help="replace an existing --out")
    p.add_argument("--json", action="store_true", help="print the export report as JSON")
    p.set_defaults(func=run, kept_on_write_failure=_kept)


def _kept(args) -> str:
    """What a failed write left (the export is written beside ``--out`` and renamed onto it when
    complete, so the temporary folder is gone and ``--out`` is as it was)."""
    state = "the earlier export is unchanged" if args.out.exists() else "nothing was written"
    return f"{state} (an export is moved to {args.out} only when complete)"


def run(args) -> int:
    import sys

    from ..config import ConfigError, from_dict, to_dict
    from ..locks import OutputLock, OutputRefused
    from ..scoring.export import (
        PARITY_TOLERANCE,
        ExportError,
        ExportParityError,
        export_checkpoint,
        resolve_checkpoint,
    )
    from ..scoring.loaders import MLLM_MODEL_TYPE
    from ..scoring.settings import ScoringConfig
    from . import UsageError

    try:
        src = resolve_checkpoint(args.checkpoint)
        base = ScoringConfig.load(args.scoring_config) if args.scoring_config else ScoringConfig.for_directory(src)
        flags = {"factors_set": args.factors_set, "variant": args.variant, "visibility_route": args.visibility_route}
        config = from_dict(ScoringConfig, {**to_dict(base), **{k: v for k, v in flags.items() if v is not None}})
    except (ExportError, ConfigError) as e:
        raise UsageError(str(e)) from None
    try:
        with OutputLock(args.out):
            report = export_checkpoint(args.checkpoint, args.out, merge_lora=args.merge_lora, scoring_config=config,
                                       overwrite=args.force, device=args.device,
                                       tolerance=PARITY_TOLERANCE if args.tolerance is None else args.tolerance,
                                       format=args.format, opset=args.opset, quantize=args.quantize)
    except ExportParityError as e:
        print(f"cleanmap export: parity check failed: {e}", file=sys.stderr)
        return 1
    except (ExportError, OutputRefused) as e:
        raise UsageError(str(e)) from None
    if args.json:
        print(json.dumps(report))
    else:
        par = report["parity"]
        layout = 'LoRA merged' if args.merge_lora else 'base + LoRA adapter'
        if report.get("model_type", MLLM_MODEL_TYPE) != MLLM_MODEL_TYPE:  # e.g. the distilled student: copied
            adapter = any(w.startswith("adapter/") for w in report.get("weights", []))
            layout = (f"{report['model_type']}, {layout}" if adapter or args.merge_lora
                      else f"{report['model_type']}, copied as saved")
        if report.get("format") == "onnx":
            o = report["onnx"]
            print(f"exported {src} -> {args.out} (ONNX {o['file']}, opset {o['opset']}, dynamic axis "
                  f"{o['batch_axis']!r} of {o['input']} {o['input_shape']})")
        else:
            print(f"exported {src} -> {args.out} ({layout}, "
                  f"{len(report['weights'])} safetensors files)")
        print(f"parity on the probe batch ({par['probe']}, {par['dtype']}): max |delta p| = "
              f"{par['max_abs_delta_p']:.2e}, max |delta C_L| = {par['max_abs_delta_c_l']:.2e} "
              f"(tolerance {par['tolerance']:g}): passed")
        for v in report.get("variants", []):
            vp = v["parity"]
            print(f"{v['file']} ({v['kind']}; {v['bytes']} bytes vs {v['float32_bytes']}): max |delta p| = "
                  f"{vp['max_abs_delta_p']:.2e}, max |delta C_L| = {vp['max_abs_delta_c_l']:.2e} (reported, not gated)")
        print(f"model card: {args.out / 'README.md'}")
    return 0
