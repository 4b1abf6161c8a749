"""Which input normalisation a packaged tower's weights were trained with, measured from its batch norms.

    python eval/tower_normalisation.py --images fixtures/real_images --out eval/results/tower_normalisation

A batch-norm layer stores the running mean and variance of its input over the training images.
Fed real photos normalised the way the weights were trained, every layer's batch statistics
should sit near its running ones; a wrong normalisation shifts them, most at the first layers.
For each candidate (ImageNet mean/std, which timm's ``efficientnet_lite0`` config names; 0.5/0.5,
which the TensorFlow Lite models use; raw 0..1) this script runs the architecture's tower
(``--architecture``, default ``tiny_cpu``) over the photos at its input size and reports, per
batch-norm layer and averaged over channels, the z-shift of the batch mean
(|mean_batch - running_mean| / sqrt(running_var)) and the log-ratio of the variances
(|log(var_batch / running_var)|), plus the mean top-1 ImageNet probability of the classifier
head the weights ship with. The smallest discrepancy names the training normalisation. Runs on
the repository's real fixture photos (road scenes, not ImageNet's classes), so the figures are
a comparison between candidates, not an accuracy.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

CANDIDATES = {"imagenet": ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225)),
              "half": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
              "raw": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=Path, default=Path("fixtures/real_images"), help="folder of photos (recursive)")
    p.add_argument("--architecture", default="tiny_cpu", help="architecture whose tower is measured")
    p.add_argument("--image-size", type=int, default=224, help="input side (default 224, the weights' own)")
    p.add_argument("--max-images", type=int, default=64, help="photos used (evenly spaced; default 64)")
    p.add_argument("--out", type=Path, default=Path("eval/results/tower_normalisation"), help="output directory")
    return p.parse_args(argv)


def measure(tower, classifier_state: dict, pixels, mean, std) -> dict:
    import torch

    x = (pixels - torch.tensor(mean)[:, None, None]) / torch.tensor(std)[:, None, None]
    rows, hooks = [], []

    def hook(module, inputs, _):
        v = inputs[0].double()
        bm, bv = v.mean((0, 2, 3)), v.var((0, 2, 3))
        rm, rv = module.running_mean.double(), module.running_var.double()
        live = (rv > 1e-6) & (bv > 1e-12)  # a channel that never fires has no statistics to compare
        rows.append({"z_shift": float(((bm - rm).abs() / rv.sqrt())[live].mean()),
                     "log_var_ratio": float((bv / rv)[live].log().abs().mean())})

    for m in tower.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            hooks.append(m.register_forward_hook(hook))
    tower.eval()
    with torch.no_grad():
        pooled = tower(x)  # (B, 1280): num_classes=0 gives the pooled features
    for h in hooks:
        h.remove()
    top1 = None
    if classifier_state:
        logits = pooled @ classifier_state["classifier.weight"].T + classifier_state["classifier.bias"]
        top1 = float(logits.softmax(-1).max(-1).values.mean())
    first = rows[:3]
    return {"first_layers_z_shift": sum(r["z_shift"] for r in first) / len(first),
            "first_layers_log_var_ratio": sum(r["log_var_ratio"] for r in first) / len(first),
            "all_layers_z_shift": sum(r["z_shift"] for r in rows) / len(rows),
            "all_layers_log_var_ratio": sum(r["log_var_ratio"] for r in rows) / len(rows),
            "mean_top1_probability": top1, "layers": len(rows)}


def main(argv=None) -> int:
    args = parse_args(argv)
    import timm
    import torch

    from cleanmap_train.atomic import write_json, write_text
    from cleanmap_train.data.images import load_image
    from cleanmap_train.model import load_architecture
    from cleanmap_train.model.packaged_weights import convert_keys
    from cleanmap_train.model.vision import create_tower, pretrained_weights_file

    cfg = load_architecture(args.architecture).vision
    tower = create_tower(cfg, pretrained=True)
    path = pretrained_weights_file(cfg)
    raw = timm.models.load_state_dict(str(path), weights_only=True)
    with torch.device("meta"):
        ref = timm.create_model(cfg.model_name, pretrained=False)
    head = {k: v for k, v in convert_keys(cfg.weights_format, raw, ref, str(path)).items() if k.startswith("classifier.")}
    files = sorted(p for p in args.images.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not files:
        print(f"{args.images}: no photos", file=sys.stderr)
        return 2
    step = max(1, len(files) // args.max_images)
    files = files[::step][:args.max_images]
    size = args.image_size
    pixels = torch.stack([torch.from_numpy(__import__("numpy").asarray(
        load_image(f).resize((size, size), 3), dtype="float32") / 255.0).permute(2, 0, 1) for f in files])
    results = {name: measure(tower, head, pixels, mean, std) for name, (mean, std) in CANDIDATES.items()}
    best = min(results, key=lambda k: results[k]["all_layers_z_shift"] + results[k]["all_layers_log_var_ratio"])
    lines = [f"# Input normalisation of `{cfg.model_name}` ({cfg.pretrained_package or path})", "",
             f"{len(files)} real photos from `{args.images}` at {size} px; batch-norm statistics of each candidate "
             "against the weights' running statistics (lower is closer).", "",
             "| normalisation | z-shift, first 3 BN | log var ratio, first 3 BN | z-shift, all BN | "
             "log var ratio, all BN | mean top-1 prob |", "|---|---|---|---|---|---|"]
    for name, r in results.items():
        top1 = "n/a" if r["mean_top1_probability"] is None else f"{r['mean_top1_probability']:.3f}"
        lines.append(f"| {name} {CANDIDATES[name][0]} / {CANDIDATES[name][1]} | {r['first_layers_z_shift']:.3f} | "
                     f"{r['first_layers_log_var_ratio']:.3f} | {r['all_layers_z_shift']:.3f} | "
                     f"{r['all_layers_log_var_ratio']:.3f} | {top1} |")
    lines += ["", f"Closest: **{best}**."]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "report.json", {"images": [str(f) for f in files], "image_size": size,
                                          "results": results, "closest": best})
    write_text(args.out / "report.md", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
