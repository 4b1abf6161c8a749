"""The demo's real-photo check: the trained scorer on real road photos and on heavily degraded
copies of the highway photos (SPEC sections 2 and 4; data_cards/real_fixtures.md).

The scorer never saw a real photo (it trains on synthetic roads). A scorer that learned lane
visibility rather than the generator's look should still rate a real highway photo above the
same photo after heavy fog, blur, darkness or rain made with the data package's own operators
(:data:`cleanmap_train.data.degrade.OPERATORS`). Writes ``real_photos/degraded/<name>/*.png``,
``scores/real.jsonl``, ``scores/real_degraded.jsonl``, ``real_photos/report.json`` / ``report.md``
and ``real_photos/examples.png``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..data.conditions import APPLY_ORDER
from ..data.degrade import OPERATORS, apply_operator
from ..data.frame import Frame
from .config import RealPhotoSettings, resolve_path
from .runner import StageContext
from .stages import open_scorer, read_jsonl

REAL_SCORES, DEGRADED_SCORES = "scores/real.jsonl", "scores/real_degraded.jsonl"
REPORT_DIR = "real_photos"


def find_photos(root: Path, globs: list[str]) -> dict[str, Path]:
    """``{id (path under root): path}`` for every file the globs match, sorted; a glob that
    matches nothing raises ``FileNotFoundError`` naming it and the root."""
    found: dict[str, Path] = {}
    for pattern in globs:
        hits = sorted(p for p in root.glob(pattern) if p.is_file())
        if not hits:
            raise FileNotFoundError(f"{root}: the photo glob {pattern!r} matches no file")
        for p in hits:
            found[p.relative_to(root).as_posix()] = p
    return dict(sorted(found.items()))


def load_rgb(path: Path, max_side: int | None = None) -> np.ndarray:
    """A photo as (H, W, 3) uint8, its longest side shrunk to ``max_side``; errors name the file."""
    try:
        with Image.open(path) as im:
            im = im.convert("RGB")
            if max_side is not None and max(im.size) > max_side:
                scale = max_side / max(im.size)
                im = im.resize((max(1, round(im.width * scale)), max(1, round(im.height * scale))), Image.BILINEAR)
            return np.asarray(im).copy()
    except (UnidentifiedImageError, OSError) as e:
        raise ValueError(f"{path}: cannot read the photo: {e}") from None


def degrade(image: np.ndarray, steps: dict[str, int], rng: np.random.Generator) -> np.ndarray:
    """Apply ``{operator: severity}`` to an RGB image in the generator's order (paint, objects,
    light and weather, camera). Operator names are those of ``OPERATORS``."""
    for op in steps:
        if op not in OPERATORS:
            raise ValueError(f"unknown degradation operator {op!r}; known: {', '.join(OPERATORS)}")
    frame = Frame(image=image)
    for op in sorted(steps, key=APPLY_ORDER.index):
        frame = apply_operator(frame, op, steps[op], rng)
    return frame.image


def make_degraded(settings: RealPhotoSettings, highway: dict[str, Path], out_dir: Path) -> dict[str, Path]:
    """Write every degraded copy as PNG; returns ``{id "<degradation>/<photo id>": png path}``.

    Copy ``j`` of photo ``i`` uses ``numpy.random.default_rng([seed, i, j])``.
    """
    made = {}
    for i, (pid, path) in enumerate(highway.items()):
        image = load_rgb(path, settings.max_side)
        for j, (name, steps) in enumerate(settings.degradations.items()):
            target = out_dir / name / (Path(pid).with_suffix(".png").as_posix().replace("/", "__"))
            target.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(degrade(image, steps, np.random.default_rng([settings.seed, i, j]))).save(target)
            made[f"{name}/{pid}"] = target
    return made


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def compare(real_rows: dict[str, dict], degraded_rows: dict[str, dict], highway_ids: list[str],
            degradations: list[str]) -> dict:
    """Mean model visibility S_L and DPCS of the highway photos and of each degradation, and the
    share of (photo, degradation) pairs where the original scores higher."""
    orig = [real_rows[i] for i in highway_ids if i in real_rows]
    out = {"n_photos": len(orig), "original": {"mean_visibility": _mean(r["visibility"] for r in orig),
                                               "mean_dpcs": _mean(r["dpcs"] for r in orig)},
           "degraded": {}}
    all_pairs = []
    for name in degradations:
        pairs = [(real_rows[i], degraded_rows[f"{name}/{i}"]) for i in highway_ids
                 if i in real_rows and f"{name}/{i}" in degraded_rows]
        vis_wins = sum(1 for o, d in pairs if o["visibility"] > d["visibility"])
        dpcs_wins = sum(1 for o, d in pairs if o["dpcs"] > d["dpcs"])
        all_pairs += pairs
        out["degraded"][name] = {"n": len(pairs), "mean_visibility": _mean(d["visibility"] for _, d in pairs),
                                 "mean_dpcs": _mean(d["dpcs"] for _, d in pairs),
                                 "visibility_higher_original": vis_wins, "dpcs_higher_original": dpcs_wins}
    deg = [d for _, d in all_pairs]
    out["all_degraded"] = {"n": len(deg), "mean_visibility": _mean(d["visibility"] for d in deg),
                           "mean_dpcs": _mean(d["dpcs"] for d in deg)}
    ov, dv = out["original"]["mean_visibility"], out["all_degraded"]["mean_visibility"]
    out["original_higher_mean_visibility"] = bool(ov is not None and dv is not None and ov > dv)
    out["pairs_visibility_original_higher"] = sum(1 for o, d in all_pairs if o["visibility"] > d["visibility"])
    out["pairs_visibility_tied"] = sum(1 for o, d in all_pairs if o["visibility"] == d["visibility"])
    out["n_pairs"] = len(all_pairs)
    return out


def _folder_means(rows: dict[str, dict]) -> dict[str, dict]:
    groups: dict[str, list[dict]] = {}
    for pid, r in rows.items():
        groups.setdefault(pid.split("/")[0], []).append(r)
    return {g: {"n": len(v), "mean_visibility": _mean(r["visibility"] for r in v),
                "mean_dpcs": _mean(r["dpcs"] for r in v), "mean_c_l": _mean(r["c_l"] for r in v)}
            for g, v in sorted(groups.items())}


def report_markdown(rep: dict) -> str:
    def f(x):
        return "-" if x is None else f"{x:.2f}"

    c = rep["comparison"]
    lines = ["# The trained scorer on real photos", "", f"**Data:** {rep['data']}", "",
             "## Real photos as they are (mean per folder)", "",
             "| folder | photos | mean visibility S_L | mean DPCS | mean C_L |", "|---|---|---|---|---|"]
    for g, v in rep["folders"].items():
        lines.append(f"| {g} | {v['n']} | {f(v['mean_visibility'])} | {f(v['mean_dpcs'])} | {f(v['mean_c_l'])} |")
    lines += ["", f"## Highway photos against heavily degraded copies of themselves ({c['n_photos']} photos)", "",
              "| images | n | mean visibility S_L | mean DPCS | pairs where the original has the higher S_L |",
              "|---|---|---|---|---|",
              f"| originals | {c['n_photos']} | {f(c['original']['mean_visibility'])} | "
              f"{f(c['original']['mean_dpcs'])} | - |"]
    for name, v in c["degraded"].items():
        steps = ", ".join(f"{k} {s}" for k, s in rep["degradations"][name].items())
        lines.append(f"| {name} ({steps}) | {v['n']} | {f(v['mean_visibility'])} | {f(v['mean_dpcs'])} | "
                     f"{v['visibility_higher_original']} of {v['n']} |")
    lines.append(f"| all degraded | {c['all_degraded']['n']} | {f(c['all_degraded']['mean_visibility'])} | "
                 f"{f(c['all_degraded']['mean_dpcs'])} | {c['pairs_visibility_original_higher']} of {c['n_pairs']} "
                 f"({c['pairs_visibility_tied']} tied) |")
    verdict = "higher" if c["original_higher_mean_visibility"] else "NOT higher"
    lines += ["", f"The originals' mean visibility is **{verdict}** than their degraded copies' "
              f"({f(c['original']['mean_visibility'])} vs {f(c['all_degraded']['mean_visibility'])}).",
              "", "S_L is the model's visibility score (0-10, route as in `model/scoring_config.json`); "
              "DPCS the model's confidence. Photos are scored as files (squashed to the model's input size); "
              "the degraded copies were made at a longest side of "
              f"{rep['max_side']} px with `cleanmap_train.data.degrade` operators.", "",
              "![examples](examples.png)", ""]
    return "\n".join(lines)


def plot_examples(real_rows, degraded_rows, highway: dict[str, Path], degraded: dict[str, Path],
                  degradations: list[str], path: Path, n_photos: int = 3) -> Path:
    """A grid: a few highway photos (rows) as they are and degraded (columns), with the model's scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = list(highway)[:: max(1, len(highway) // n_photos)][:n_photos]
    cols = ["original", *degradations]
    fig, axes = plt.subplots(len(ids), len(cols), figsize=(2.6 * len(cols), 1.8 * len(ids)), squeeze=False)
    for r, pid in enumerate(ids):
        for c, name in enumerate(cols):
            key = pid if name == "original" else f"{name}/{pid}"
            src = highway[pid] if name == "original" else degraded[key]
            row = (real_rows if name == "original" else degraded_rows).get(key)
            ax = axes[r][c]
            ax.imshow(load_rgb(src, 320))
            ax.set_xticks([])
            ax.set_yticks([])
            if row is not None:
                ax.set_title(f"{name}: S_L {row['visibility']}, DPCS {row['dpcs']:.1f}", fontsize=7)
        axes[r][0].set_ylabel(pid.split("/")[-1], fontsize=7)
    fig.suptitle("Real highway photos (fixtures) and degraded copies, scored by the demo's model", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def stage_real_photos(ctx: StageContext) -> dict:
    """Score the real photos and degraded copies of the highway photos; compare their means."""
    from ..scoring import score_dataset
    from ..scoring.inputs import ImageInputs, InputItem

    s = ctx.config.real
    root = resolve_path(s.root)
    photos, highway = find_photos(root, s.photos), find_photos(root, s.highway)
    out_dir = ctx.path(REPORT_DIR)
    degraded = make_degraded(s, highway, out_dir / "degraded")
    ctx.say(f"{len(photos)} real photos under {s.root}; {len(degraded)} degraded copies of {len(highway)} highway "
            f"photos ({', '.join(s.degradations)})")
    scorer = open_scorer(ctx)
    rows = {}
    for rel, items in ((REAL_SCORES, photos), (DEGRADED_SCORES, degraded)):
        target = ctx.path(rel)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.unlink(missing_ok=True)
        inputs = ImageInputs([InputItem(i, path=p) for i, p in items.items()], str(root))
        score_dataset(scorer, inputs, target, progress=False)
        rows[rel] = {str(r["id"]): r for r in read_jsonl(target) if not r.get("error")}
        bad = [r for r in read_jsonl(target) if r.get("error")]
        if bad:
            raise ValueError(f"{target}: {len(bad)} photo(s) could not be scored: {bad[0]['error']}")
    comparison = compare(rows[REAL_SCORES], rows[DEGRADED_SCORES], list(highway), list(s.degradations))
    rep = {"data": f"real photos from {s.root} (public fixtures with their licences, data_cards/real_fixtures.md; "
                   "not the paper's data) and copies degraded here with the data package's operators; the "
                   "scorer was trained on synthetic images only",
           "photos": list(photos), "highway": list(highway), "degradations": s.degradations,
           "max_side": s.max_side, "folders": _folder_means(rows[REAL_SCORES]), "comparison": comparison}
    (out_dir / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    (out_dir / "report.md").write_text(report_markdown(rep))
    plot_examples(rows[REAL_SCORES], rows[DEGRADED_SCORES], highway, degraded, list(s.degradations),
                  out_dir / "examples.png")
    o, d = comparison["original"]["mean_visibility"], comparison["all_degraded"]["mean_visibility"]
    ctx.say(f"highway photos: mean S_L {o:.2f} as they are, {d:.2f} degraded "
            f"({comparison['pairs_visibility_original_higher']} of {comparison['n_pairs']} pairs original higher)")
    return {"n_photos": len(photos), "n_highway": len(highway), "n_degraded": len(degraded),
            "folders": rep["folders"], "comparison": comparison}
