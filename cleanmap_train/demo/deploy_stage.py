"""The demo's ``deploy`` stage: from the exported scorer to a model a vehicle runs (docs/method.md,
"Known differences from the paper": the distilled student).

A vision-only student is distilled from the demo's exported model (``model/``) with
``recipes/distill_student.yaml`` (:mod:`cleanmap_train.distill`: the teacher's distributions cached
once per image, then KD + CE on the demo's training images) for ``deploy.steps`` steps, exported to
ONNX (float32, and the static int8 form when ``deploy.quantize``), and run through ``score_dataset``
on the synthetic held-out set and on the held-out real photos and their degraded copies of the
real-photo stage (the same pixels, rendered again). Beside the teacher's rows of those images it
reports, per form: SRCC of E[S] per factor and of DPCS against the teacher, the share of images
whose S_L equals the teacher's (:mod:`cleanmap_train.evaluation.agreement`), ms per image at
batch 1, images per second at batch 32 (the teacher's too, every form in this process in turn on
the same decoded held-out images, ``deploy.threads`` threads) and the weights' size on disk.
Writes ``deploy/report.json`` and ``deploy/report.md``; the student run is ``deploy/train``, the
exports ``deploy/onnx`` and ``deploy/onnx_int8``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

from ..config import ConfigError
from ..jsonl import read_jsonl
from ..scoring.speed import THROUGHPUT_BATCH, scorer_speed, warm_up
from .config import resolve_path
from .runner import StageContext

REPORT_DIR = "deploy"
#: Agreement the issue of a deployable student asks for (SRCC against the teacher).
AGREEMENT_TARGET = 0.95


def distill_recipe(ctx: StageContext):
    """The distillation recipe of the stage: the YAML, the stage's sizes, then ``deploy.overrides``.

    The student's input side is its architecture's (chosen by measured agreement and speed, see
    docs/deployment.md, "The distilled student"), not the teacher's: the images are resized by its own
    transform."""
    from ..train import load_recipe
    from .stages import MODEL_DIR, TRAIN_DIR

    d = ctx.config.deploy
    sizes = [f"distill.teacher={ctx.path(MODEL_DIR)}", f"data.path={ctx.path(TRAIN_DIR)}",
             f"run.output_dir={ctx.path(REPORT_DIR, 'train')}", f"run.max_steps={d.steps}",
             f"run.batch_size={d.batch_size}", f"run.eval_steps={d.steps}", "run.save_steps=null",
             f"data.max_train_rows={d.max_train_rows}", "data.eval_max_rows=64", "data.eval_fraction=0.02",
             "run.progress_bar=false", f"run.cpu_threads={d.train_threads}", "tracking.report_to=[]"]
    return load_recipe(resolve_path(d.recipe), sizes + list(d.overrides))


def agreement(teacher: dict[str, dict], student: dict[str, dict], keys: tuple[str, ...]) -> dict:
    """Over the ids both scored: SRCC of E[S] per factor and of DPCS, the S_L-equal share; n
    (:func:`cleanmap_train.evaluation.agreement.agreement_by_id`)."""
    from ..evaluation.agreement import agreement_by_id

    return agreement_by_id(teacher, student, keys)


def max_delta_p(a: dict[str, dict], b: dict[str, dict], keys: tuple[str, ...]) -> float:
    """The largest |P_a - P_b| over the ids both scored, every factor's 11 answers and C_L."""
    ids = sorted(set(a) & set(b))
    return max(max(abs(a[i]["c_l"] - b[i]["c_l"]), *(abs(x - y) for k in keys
                   for x, y in zip(a[i]["distributions"][k], b[i]["distributions"][k], strict=True)))
               for i in ids)


def timings(scorers: dict, images: list, threads: int) -> dict[str, dict]:
    """ms/image at batch 1 (median over ``images``, each alone) and images/s at batch 32 (one pass
    over ``images`` after a warm-up batch), every scorer in turn in this process."""
    import torch

    torch.set_num_threads(threads)
    out = {}
    for name, scorer in scorers.items():
        warm_up(scorer, images)
        out[name] = scorer_speed(scorer, images)
    return out


def _rows_by_id(path: Path) -> dict[str, dict]:
    rows = read_jsonl(path)
    bad = [r for r in rows if r.get("error")]
    if bad:
        raise ValueError(f"{path}: {len(bad)} row(s) without scores, e.g. {bad[0]['id']}: {bad[0]['error']}")
    return {str(r["id"]): r for r in rows}


def _score(scorer, source, target: Path) -> dict[str, dict]:
    from ..scoring import score_dataset

    target.parent.mkdir(parents=True, exist_ok=True)
    target.unlink(missing_ok=True)
    score_dataset(scorer, source, target, progress=False)
    return _rows_by_id(target)


def _real_images(ctx: StageContext, tmp: Path):
    """The real-photo stage's clear photos and degraded copies, rendered again into ``tmp`` (the
    same settings, so the same pixels) as score-runner inputs; their teacher rows."""
    from ..data.real_split import heldout_photos
    from ..scoring.inputs import ImageInputs, InputItem
    from .real_photos import DEGRADED_SCORES, REAL_SCORES, make_images, select_photos

    s = ctx.config.real
    photos = select_photos(heldout_photos(resolve_path(s.root)), s.max_photos)
    clear, _, copy_paths = make_images(s, photos, tmp)
    items = [InputItem(i, path=p) for i, p in {**clear, **copy_paths}.items()]
    teacher = {**_rows_by_id(ctx.path(REAL_SCORES)), **_rows_by_id(ctx.path(DEGRADED_SCORES))}
    return ImageInputs(items, str(tmp)), teacher, len(clear)


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*.safetensors")) if path.is_dir() else path.stat().st_size


def stage_deploy(ctx: StageContext) -> dict:
    """Distil, export to ONNX, score the held-out sets, compare with the teacher (see the module)."""
    d = ctx.config.deploy
    report_dir = ctx.path(REPORT_DIR)
    if not d.enabled:
        report_dir.mkdir(parents=True, exist_ok=True)
        rep = {"enabled": False}
        (report_dir / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
        (report_dir / "report.md").write_text("The deploy stage is off (`deploy.enabled=false`).\n")
        ctx.say("deploy.enabled is false: no student")
        return rep
    import importlib.util

    missing = [m for m in ("onnx", "onnxruntime") if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(f"the deploy stage exports ONNX and needs {' and '.join(missing)}: pip install "
                          "'cleanmap_train[onnx]', or run the demo with deploy.enabled=false")
    import datasets

    from ..distill.onnx_scorer import OnnxStudentScorer
    from ..factors import resolve_factor_set
    from ..scoring import ScoringConfig, export_checkpoint, load_scorer
    from ..train import train
    from .stages import HELDOUT_DIR, HELDOUT_SCORES, MODEL_DIR

    recipe = distill_recipe(ctx)
    shutil.rmtree(report_dir, ignore_errors=True)
    t0 = time.perf_counter()
    result = train(recipe)
    train_seconds = time.perf_counter() - t0
    ctx.say(f"distilled a {recipe.model.architecture} student from {MODEL_DIR}/: {result.global_step} steps of "
            f"{recipe.run.batch_size} images in {train_seconds:.0f} s")
    forms = {"ONNX float32": report_dir / "onnx"}
    if d.quantize:
        forms["ONNX int8 (static)"] = report_dir / "onnx_int8"
    exports = {}
    for name, out in forms.items():
        rep = export_checkpoint(report_dir / "train" / "final", out, format="onnx",
                                quantize="int8" if "int8" in name else None, overwrite=True)
        variants = rep.get("variants") or []
        exports[name] = (variants[0] if variants else rep)["parity"]["max_abs_delta_p"]
    teacher_dir = ctx.path(MODEL_DIR)
    config = ScoringConfig.for_directory(teacher_dir, batch_size=THROUGHPUT_BATCH)
    keys = resolve_factor_set(config.factors_set)
    teacher = load_scorer(teacher_dir, config=config, device="cpu")
    students = {name: OnnxStudentScorer(out, config, threads=d.threads) for name, out in forms.items()}
    heldout = datasets.load_from_disk(str(ctx.path(HELDOUT_DIR)))
    teacher_heldout = _rows_by_id(ctx.path(HELDOUT_SCORES))
    table: dict[str, dict] = {"teacher": {"bytes_on_disk": _size(teacher_dir)}}
    with tempfile.TemporaryDirectory() as tmp:
        real_inputs, teacher_real, n_clear = _real_images(ctx, Path(tmp))
        rows = {}
        for name, scorer in students.items():
            slug = forms[name].name
            rows[name] = _score(scorer, heldout, report_dir / f"{slug}_heldout.jsonl")
            table[name] = {
                "bytes_on_disk": scorer.onnx_file.stat().st_size, "export_parity_max_abs_delta_p": exports[name],
                "heldout": agreement(teacher_heldout, rows[name], keys),
                "real": agreement(teacher_real, _score(scorer, real_inputs, report_dir / f"{slug}_real.jsonl"),
                                  keys)}
    first = next(iter(students))
    for name in list(students)[1:]:  # the int8 form against float32 on the same held-out images
        table[name]["max_abs_delta_p_vs_float32"] = max_delta_p(rows[first], rows[name], keys)
        table[name]["vs_float32"] = agreement(rows[first], rows[name], keys)
    n_time = min(d.timing_images, len(heldout))
    images = [heldout[i]["image"].convert("RGB") for i in range(n_time)]
    for name, t in timings({"teacher": teacher, **students}, images, d.threads).items():
        table[name].update(t)
    base = table["teacher"]["images_per_second_batch32"]
    for name in students:
        table[name]["speedup_batch32"] = table[name]["images_per_second_batch32"] / base
    saved = json.loads((report_dir / "train" / "final" / "config.json").read_text())
    cache_info = json.loads((report_dir / "train" / "teacher_cache.json").read_text())
    rep = {"enabled": True, "student": {"architecture": recipe.model.architecture, "steps": result.global_step,
                                        "batch_size": recipe.run.batch_size, "train_seconds": round(train_seconds, 1),
                                        "image_size": saved["vision"]["image_size"], "init": saved["weights"]["init"],
                                        "tower": saved.get("tower", "own"), "head": saved["head"],
                                        "kd_ratio": recipe.distill.kd_ratio,
                                        "clarity_logit_weight": recipe.distill.clarity_logit_weight,
                                        "train_rows": cache_info["train"]["reused"] + cache_info["train"]["computed"],
                                        "teacher_inputs": cache_info["train"].get("teacher_inputs", "images")},
           "factors": list(keys), "n_heldout": len(heldout), "n_real": len(teacher_real), "n_real_clear": n_clear,
           "timing": {"images": n_time, "threads": d.threads, "throughput_batch": THROUGHPUT_BATCH},
           "target": AGREEMENT_TARGET, "forms": table}
    (report_dir / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    (report_dir / "report.md").write_text("\n".join(deploy_markdown(rep)) + "\n")
    for name in students:
        m = table[name]
        ctx.say(f"{name}: DPCS SRCC vs teacher {_f(m['heldout']['dpcs_srcc'])} held-out, {_f(m['real']['dpcs_srcc'])} "
                f"real; S_L equal {_f(m['heldout']['s_l_equal'])} held-out, {_f(m['real']['s_l_equal'])} real; {m['ms_per_image_batch1']:.2f} ms/image, {m['images_per_second_batch32']:.0f} images/s "
                f"({m['speedup_batch32']:.1f}x the teacher), {m['bytes_on_disk'] / 1e6:.2f} MB")
    return rep


def _f(v, d: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{d}f}"


def deploy_markdown(rep: dict) -> list[str]:
    """The stage's table (what ``deploy/report.md`` holds and the run's README shows)."""
    if not rep.get("enabled"):
        return ["The deploy stage is off (`deploy.enabled=false`)."]
    s, t = rep["student"], rep["timing"]
    what = (f"the teacher's own frozen tower (copied and checked equal, input {s['image_size']} px) and a head over its "
            f"token grid ({_head_words(s['head'])}), trained on the tower tokens of the train stage's cache, the teacher "
            f"run from the same tokens" if s.get("tower") == "teacher" else
            f"its own tower (input {s['image_size']} px, {s.get('init', 'random')} start), trained end to end")
    lines = [f"A `{s['architecture']}` student ({what}) distilled from the demo's model for {s['steps']} steps of "
             f"{s['batch_size']} images ({s['train_seconds']:.0f} s, kd_ratio {s['kd_ratio']}, clarity_logit_weight "
             f"{s.get('clarity_logit_weight', 0.0)}, {s['train_rows']} training images), exported to ONNX. Agreement = SRCC against the teacher's "
             f"rows of the same images: E[S] per factor (the lowest of the {len(rep['factors'])} factors shown) and "
             f"DPCS, and the share of images whose S_L = round(10 C_L) equals the teacher's, on the {rep['n_heldout']} synthetic held-out images and on the {rep['n_real']} held-out real "
             f"images ({rep['n_real_clear']} photos and their degraded copies). Speed: {t['images']} held-out images, "
             f"{t['threads']} thread(s), every form in one process in turn, on shared CPU cores (a rough figure). "
             f"Target: SRCC >= {rep['target']}.", "",
             "| form | MB | ms/image (b=1) | images/s (b=32) | x teacher | DPCS SRCC held-out | min E[S] SRCC "
             "held-out | S_L equal held-out | DPCS SRCC real | min E[S] SRCC real | S_L equal real |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, m in rep["forms"].items():
        if name == "teacher":
            lines.append(f"| teacher (exported MLLM) | {m['bytes_on_disk'] / 1e6:.2f} | {m['ms_per_image_batch1']:.2f} | "
                         f"{m['images_per_second_batch32']:.0f} | 1.0 | 1 | 1 | 1 | 1 | 1 | 1 |")
            continue
        h, r = m["heldout"], m["real"]
        lines.append(f"| student {name} | {m['bytes_on_disk'] / 1e6:.2f} | {m['ms_per_image_batch1']:.2f} | "
                     f"{m['images_per_second_batch32']:.0f} | {m['speedup_batch32']:.1f} | {_f(h['dpcs_srcc'])} | "
                     f"{_f(h['min_factor_srcc'])} | {_f(h.get('s_l_equal'))} | {_f(r['dpcs_srcc'])} | "
                     f"{_f(r['min_factor_srcc'])} | {_f(r.get('s_l_equal'))} |")
    name = next(n for n in rep["forms"] if n != "teacher")
    per = rep["forms"][name]["heldout"]["expected_score_srcc"]
    lines += ["", f"E[S] SRCC per factor, {name}, held-out: "
              + ", ".join(f"{k} {_f(v)}" for k, v in per.items()) + "."]
    lines.append("Upload decision (DPCS >= 7, the paper's update threshold) the same as the teacher's: "
                 + ", ".join(f"{n} {_f(m['heldout'].get('upload_equal'))} held-out / {_f(m['real'].get('upload_equal'))} real"
                             for n, m in rep["forms"].items() if n != "teacher")
                 + f" (the teacher uploads {_f(per_teacher_share(rep, 'heldout'))} of the held-out images and "
                   f"{_f(per_teacher_share(rep, 'real'))} of the real ones).")
    for n, m in rep["forms"].items():
        if "max_abs_delta_p_vs_float32" in m:
            vs = m.get("vs_float32") or {}
            lines.append(f"{n} against ONNX float32 on the held-out images: largest |delta P| over every answer "
                         f"probability and C_L {m['max_abs_delta_p_vs_float32']:.4f}; DPCS SRCC {_f(vs.get('dpcs_srcc'))}, "
                         f"S_L equal {_f(vs.get('s_l_equal'))}.")
    return lines


def per_teacher_share(rep: dict, part: str) -> float | None:
    """The share of images the teacher would upload (DPCS >= 7) on ``part`` (held-out or real)."""
    forms = [m for n, m in rep["forms"].items() if n != "teacher"]
    return forms[0][part].get("teacher_upload_share") if forms else None


def _head_words(head: dict) -> str:
    if head.get("layers"):
        return f"{head['layers']} transformer layer(s) of width {head['width']}"
    norm = "a LayerNorm, " if head.get("norm") else ""
    return f"{norm}the tokens flattened into {head['hidden']} hidden units" if head.get("hidden") else f"{norm}linear"


def deploy_summary(rep: dict) -> dict:
    """The headline figures of the stage (``summary.json``): per student form, agreement and speed."""
    return {"student": rep["student"], "target": rep["target"], "forms": {
        name: {"dpcs_srcc_heldout": m["heldout"]["dpcs_srcc"], "min_factor_srcc_heldout": m["heldout"]["min_factor_srcc"],
               "dpcs_srcc_real": m["real"]["dpcs_srcc"], "min_factor_srcc_real": m["real"]["min_factor_srcc"],
               "s_l_equal_heldout": m["heldout"].get("s_l_equal"), "s_l_equal_real": m["real"].get("s_l_equal"),
               "upload_equal_heldout": m["heldout"].get("upload_equal"), "upload_equal_real": m["real"].get("upload_equal"),
               "ms_per_image_batch1": m["ms_per_image_batch1"], "speedup_batch32": m["speedup_batch32"],
               "megabytes": m["bytes_on_disk"] / 1e6}
        for name, m in rep["forms"].items() if name != "teacher"}}
