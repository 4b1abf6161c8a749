"""The end-to-end demo: every stage on tiny settings, the run's README and summary.json,
skipping, bad input.

One module-scoped run trains the tiny recipe (3 tower-pretraining steps, then 2 prompt
fine-tuning steps) on 24 synthetic images plus one degraded copy of each real training photo and
runs every stage after it; the other tests read what it wrote. The stage machinery, the README's
target and C_L wording and the input checks are also tested on their own, without a model.
"""

from __future__ import annotations

import io
import json
import os
import re
from pathlib import Path

import datasets
import numpy as np
import pytest

from cleanmap_train.cli import main
from cleanmap_train.config import ConfigError, from_dict
from cleanmap_train.data.images import ImageDecodeError, load_image
from cleanmap_train.data.real_split import heldout_photos, load_real_split
from cleanmap_train.demo import (
    DemoConfig,
    Stage,
    StageContext,
    load_demo_config,
    run_demo,
    run_stages,
)
from cleanmap_train.demo.readme import _raw_c_l_lines, scorer_targets
from cleanmap_train.demo.real_photos import make_images, photo_frame, select_photos
from cleanmap_train.factors import FACTOR_KEYS
from cleanmap_train.fusion import ReplayConfidence
from cleanmap_train.fusion.simulator import SimulatedConfidence, Traversal

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

MAP = "fixtures/real_maps/lanelet2_karlsruhe/mapping_example.osm"
TINY = {
    "data": {"n_train": 24, "n_heldout": 12, "num_proc": 1, "real_per_photo": 1, "real_paint_removed": False},
    "train": {"overrides": ["run.max_steps=2", "run.save_steps=null", "data.eval_max_rows=2",
                            "pretrain.steps=3", "pretrain.batch_size=4", "pretrain.logging_steps=1",
                            "model.overrides.vision.image_size=64", "tracking.report_to=[]",
                            "run.progress_bar=false"]},
    "score": {"batch_size": 16},
    "real": {"max_photos": 2, "degradations": {"fog": {"operator": "fog"}}, "severities": [3, 9], "max_side": 128},
    "alignment": {"bootstrap_resamples": 20},
    "fusion": {"n_link_areas": 1, "maps_per_area": 3, "images_per_map": 2},
    # the default student (the teacher's tower, its tokens from the train stage's cache), a narrow head
    "deploy": {"steps": 2, "batch_size": 8, "max_train_rows": 16, "timing_images": 4, "train_threads": 1,
               "overrides": ["model.overrides.head.hidden=32"]},  # tests/test_demo_deploy.py
}
STAGES = ("table1", "data", "train", "export", "score", "real_photos", "culane", "alignment", "fusion", "deploy",
          "fusion_student", "readme")


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    log = io.StringIO()
    status = run_demo(out, from_dict(DemoConfig, TINY), log=log, command="cleanmap demo --out run (test)")
    return out, status, log.getvalue()


@pytest.mark.slow
def test_every_stage_runs_and_reports_progress(demo_run):
    out, status, log = demo_run
    assert list(status) == list(STAGES)
    assert all(s["status"] == "ran" for s in status.values())
    for k, name in enumerate(STAGES, 1):
        assert f"== [{k}/{len(STAGES)}] {name}:" in log
    assert log.count("   done in ") == len(STAGES)


@pytest.mark.slow
def test_outputs_and_figures(demo_run):
    out, status, _ = demo_run
    summary = json.loads((out / "summary.json").read_text())
    al = summary["alignment"]
    assert status["alignment"]["result"]["n"] == 12 and al["oracle_dpcs"]["n"] == 12
    assert 0.0 <= al["dpcs"]["mae"] <= 10.0 and 0.0 <= al["gcs"]["mae"] <= 10.0
    rep = json.loads((out / "alignment" / "report.json").read_text())
    assert "oracle labels from the synthetic generator" in rep["data"]
    real = status["real_photos"]["result"]
    assert real["n_photos"] == 2 and real["n_degraded"] == 2 and real["comparison"]["n_pairs"] == 2
    assert real["ordering"]["s_l"]["overall"]["all_pairs"]["n_pairs"] == 4  # 2 clear photos x 2 copies
    assert len((out / "scores" / "real.jsonl").read_text().splitlines()) == 2
    held = [p.id.replace("/", "__").replace(".jpg", ".png") for p in select_photos(heldout_photos(), 2)]
    assert held[1] == "udacity_highway__straight_lines1.png"  # two photos: one per camera, the largest folders first
    assert (out / "real_photos" / "degraded" / "fog" / "s3" / held[0]).is_file()  # photo 0: severity 3
    assert (out / "real_photos" / "degraded" / "fog" / "s9" / held[1]).is_file()  # photo 1: severity 9
    for f in ("alignment/histograms.png", "alignment/scatter.png", "alignment/factor_table.md",
              "real_photos/examples.png", "real_photos/photos.png", "real_photos/report.md", "fusion/model/ame.png",
              "fusion/model/link_area.png", "fusion/traversal_examples.png", "table1.md"):
        assert (out / f).stat().st_size > 0, f


@pytest.mark.slow
def test_data_mixes_synthetic_images_with_the_real_training_photos(demo_run):
    _, status, _ = demo_run
    d = status["data"]["result"]
    n_photos = len(load_real_split().train)
    assert d["mix"] == "balanced" and d["image_size"] == 64
    assert (d["train"]["n"], d["train"]["seed"], d["train"]["n_real"]) == (24, 0, n_photos) and n_photos == 237
    assert (d["heldout"]["n"], d["heldout"]["seed"]) == (12, 1) and "n_real" not in d["heldout"]
    assert 0.0 <= d["train"]["label_dpcs_mean"] <= 10.0


@pytest.mark.slow
def test_training_summary_has_both_stages(demo_run):
    out, status, _ = demo_run
    t = json.loads((out / "summary.json").read_text())["train"]
    pre = json.loads((out / "train" / "pretrain" / "summary.json").read_text())
    assert t["steps"] == 2 and t["pretrain"]["steps"] == 3 == pre["steps"] and len(pre["losses"]) == 3
    assert t["pretrain"]["first_loss"] == pre["losses"][0]["loss"] > 0
    assert t["pretrain"]["last_loss"] == pre["losses"][-1]["loss"] > 0
    assert t["pretrain"]["train_seconds"] == pre["train_seconds"]
    assert 0 < t["pretrain"]["train_seconds"] + t["finetune_seconds"] <= t["seconds"]
    r = status["train"]["result"]
    assert r["pretrain"]["batch_size"] == 4 and r["pretrain"]["loaded"] is False
    assert r["monitor"] == {"eval_fraction": 0.05, "eval_max_rows": 2} and r["eval"]["eval_images"] == 2
    # the run records how its held-out rows were chosen, and the export's model card says so
    split = json.loads((out / "train" / "train_summary.json").read_text())["heldout_split"]
    assert split["groups_on_both_sides"] == 0 and split["evaluated_rows"] == 2
    assert f"Held-out rows: {split['rows']} of {split['rows'] + split['train_rows']} rows" in \
        (out / "model" / "README.md").read_text()
    assert 0.0 <= r["eval"]["eval_mae/visibility"] <= 10.0


@pytest.mark.slow
def _labelled(out) -> dict[str, int]:
    """Held-out images with a label per factor (wear and occlusion are null where the paint cannot be seen)."""
    held = datasets.load_from_disk(str(out / "data" / "heldout")).remove_columns("image")
    return {k: sum(v is not None for v in held[k]) for k in FACTOR_KEYS}


def test_alignment_summary_checks_the_targets_from_the_numbers(demo_run):
    out, status, _ = demo_run
    al = json.loads((out / "summary.json").read_text())["alignment"]
    table = json.loads((out / "alignment" / "factor_table.json").read_text())
    assert list(al["factors"]) == ["blur_day", "illumination", "degradation", "occlusion", "visibility"]
    labelled = _labelled(out)
    assert all(table["factors"][k]["n"] == labelled[k] for k in al["factors"])
    assert labelled["blur_day"] == labelled["visibility"] == 12 and labelled["degradation"] >= 6
    for k, e in al["factors"].items():
        assert e["learned"] == (e["mae"] < e["mae_median"])
        assert al["targets"][f"factor/{k}"] == (e["srcc"] is not None and e["srcc"] >= 0.85 and e["learned"])
    assert set(al["s_l"]) == {"log_odds", "raw"}
    for e in al["s_l"].values():
        assert 0.0 <= e["c_l_range"][0] <= e["c_l_range"][1] <= 1.0
    s_l = al["s_l"]["log_odds"]["srcc"]
    assert al["targets"]["s_l"] == (s_l is not None and s_l >= 0.9)
    d = al["dpcs_vs_label"]
    assert al["targets"]["dpcs"] == (d["srcc"] is not None and d["srcc"] >= 0.9 and d["mae"] <= 1.0)
    assert d["mae"] == pytest.approx(al["oracle_dpcs"]["mae"])  # the same comparison, written twice
    assert al["targets_total"] == 7 and al["targets_met"] == sum(al["targets"].values())


@pytest.mark.slow
def test_real_photo_summary_has_the_ordering_shares(demo_run):
    out, status, _ = demo_run
    rs = json.loads((out / "summary.json").read_text())["real_photos"]
    assert rs["target"] == 0.9 and set(rs) == {"target", "s_l", "expected_visibility"}
    for m in ("s_l", "expected_visibility"):
        o, mod = rs[m]["overall"], rs[m]["moderate"]
        assert o["n_pairs"] == 4 and o["share_ordered"] == pytest.approx(o["ordered"] / 4)
        assert mod["n_pairs"] == 2  # only the severity-3 copy is moderate: 2 clear photos x 1 copy
        assert rs[m]["target_met"] == {"overall": o["share_ordered"] >= 0.9, "moderate": mod["share_ordered"] >= 0.9}
        cell = status["real_photos"]["result"]["ordering"][m]["by_severity"]["3"]["all_pairs"]
        assert (mod["ordered"], mod["tied"]) == (cell["ordered"], cell["tied"])


@pytest.mark.slow
def test_fusion_uses_model_confidences_on_shared_geometry(demo_run):
    out, status, _ = demo_run
    records = [json.loads(line) for line in (out / "fusion" / "traversals.jsonl").read_text().splitlines()]
    assert len(records) == 3 and all(len(r["model_dpcs"]) == 2 and len(r["oracle_dpcs"]) == 2 for r in records)
    table = json.loads((out / "fusion" / "model" / "table.json").read_text())
    assert table["confidence_source"] == "ModelConfidence"
    # a local map's confidence is the mean of the model's (clipped) image DPCS
    want = sorted((round(float(np.mean(np.clip(r["model_dpcs"], 0, 10))), 3) for r in records), reverse=True)
    assert table["rows"][0]["map_confidences"] == pytest.approx(want, abs=1e-3)
    # baseline fuses every map whatever the confidences: the same AME (up to the float rounding of a
    # different fusion order) means the same simulated geometry under every confidence source
    ame = status["fusion"]["result"]["mean_ame"]
    assert set(ame) == {"model", "oracle_labels", "simulated"}
    assert ame["model"]["baseline"] == pytest.approx(ame["oracle_labels"]["baseline"], rel=1e-9)
    assert ame["model"]["baseline"] == pytest.approx(ame["simulated"]["baseline"], rel=1e-9)


def _pct(x):
    return f"{100 * x:.0f}%"


def _srcc(v):
    return "-" if v is None else f"{v:.3f}"


@pytest.mark.slow
def test_run_readme_links_resolve(demo_run):
    out, _, _ = demo_run
    text = (out / "README.md").read_text()
    for heading in ("Alignment on the held-out set", "Real photos", "Map fusion with the model's confidences",
                    "None of these numbers is the paper's", "cleanmap demo --out run (test)"):
        assert heading in text
    for stale in ("SPEC", "issue ", "NOTES"):  # nothing a user's clone cannot follow
        assert stale not in text, stale
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert len(links) >= 15
    for link in ("real_photos/report.md", "real_photos/photos.png", "real_photos/examples.png",
                 "alignment/factor_table.md"):
        assert link in links, link
    for link in links:
        assert (out / link).exists(), link


@pytest.mark.slow
def test_run_readme_data_and_training_sections(demo_run):
    out, _, _ = demo_run
    text = (out / "README.md").read_text()
    t = json.loads((out / "summary.json").read_text())["train"]
    assert "plus degraded copies of the real *training* photos" in text  # what data this is
    assert ("**Training set** (286 images): 24 synthetic images of the `balanced` mix (seed 0; every factor "
            "spread over 0..10) plus 237 degraded copies of the real training photos") in text
    assert "plus 25 real CULane frames of the training clip" in text
    assert "**Held-out set**: 12 synthetic images of the same mix with seed 1" in text
    p = t["pretrain"]
    assert ("1. **First stage** (ours: the paper starts from a pretrained MLLM; `train/pretrain/summary.json`): "
            "3 optimizer steps of 4 training images through the tower's cached tokens") in text
    assert (f"loss {p['first_loss']:.3f} at step 1 -> {p['last_loss']:.3f} at step 3, in "
            f"{p['train_seconds']:.0f} s.") in text
    assert "2. **Prompt fine-tuning**" in text and "2 optimizer steps over" in text
    assert f"{t['finetune_seconds']:.0f} s of training steps; last training loss {t['last_loss']:.3f}" in text
    assert "| prompt | SRCC | MAE | MAE of the median answer |" in text


@pytest.mark.slow
def test_run_readme_factor_table_and_targets(demo_run):
    out, _, _ = demo_run
    text = (out / "README.md").read_text()
    al = json.loads((out / "summary.json").read_text())["alignment"]
    labelled = _labelled(out)
    for k, e in al["factors"].items():
        row = f"| {k} | {labelled[k]} | {_srcc(e['srcc'])}"
        assert row in text, row
        assert (f"| {e['mae']:.2f} | {e['mae_median']:.2f} | {'yes' if e['learned'] else 'no'} |") in text
    raw, ours = al["s_l"]["raw"], al["s_l"]["log_odds"]
    assert f"| raw, the paper's: C_L = sigmoid(logit of \"clear\") | 12 | {_srcc(raw['srcc'])}" in text
    assert "| log_odds, ours: C_L = sigmoid(logit \"clear\" - logit \"unclear\") (scores the DPCS) | 12 |" in text
    assert f"C_L between {raw['c_l_range'][0]:.4f} and {raw['c_l_range'][1]:.4f}" in text
    assert f"**{al['targets_met']} of 7 met**" in text
    assert f"| S_L (log_odds C_L) vs the visibility label: SRCC >= 0.9 | SRCC {_srcc(ours['srcc'])} | " \
           f"{'**met**' if al['targets']['s_l'] else '**not met**'} |" in text
    d = al["dpcs_vs_label"]
    assert f"SRCC {_srcc(d['srcc'])}, MAE {d['mae']:.2f} | {'**met**' if al['targets']['dpcs'] else '**not met**'} |" \
        in text
    assert "goal of issue" not in text and "SRCC >= 0.8 " not in text


@pytest.mark.slow
def test_run_readme_real_photo_section(demo_run):
    out, status, _ = demo_run
    text = (out / "README.md").read_text()
    r = status["real_photos"]["result"]
    assert f"**Data:** {r['data']}. The scorer trained on synthetic images and degraded copies of the *training* " \
           "side of the same split; none of these photos." in text
    assert ("| severity | S_L, all pairs | S_L, same photo | E[S], all pairs | E[S], same photo |") in text
    for sev in ("3", "9"):
        c = r["ordering"]["s_l"]["by_severity"][sev]["all_pairs"]
        assert f"| {sev} | {_pct(c['share_ordered'])} ({c['tied']} tied / 2) |" in text
    o = r["ordering"]["expected_visibility"]["overall"]["same_photo"]
    assert f"**{_pct(o['share_ordered'])} ({o['tied']} tied / 2)** |" in text
    m = r["ordering"]["s_l"]["moderate"]["all_pairs"]
    met = "**met**" if r["target_met"]["s_l"]["moderate"] else "**not met**"
    assert (f"- S_L (the row's visibility): moderate severities {m['ordered']} of 2 pairs ordered "
            f"({_pct(m['share_ordered'])}; {m['tied']} tied, {m['reversed']} reversed) against the 90% target: "
            f"{met}") in text
    a = r["ordering"]["s_l"]["overall"]["all_pairs"]
    assert f"all severities {a['ordered']} of 4 pairs ordered ({_pct(a['share_ordered'])}; {a['tied']} tied" in text


@pytest.mark.slow
def test_second_run_skips_and_a_changed_section_reruns_its_stages(demo_run):
    out, _, _ = demo_run
    log = io.StringIO()
    again = run_demo(out, from_dict(DemoConfig, TINY), log=log)
    assert all(s["status"] == "skipped" for s in again.values()), again
    assert "skipped, outputs exist" in log.getvalue()
    changed = dict(TINY, alignment={"bootstrap_resamples": 30})
    third = run_demo(out, from_dict(DemoConfig, changed), log=io.StringIO())
    assert [n for n, s in third.items() if s["status"] == "ran"] == ["alignment", "readme"]


# --------------------------------------------------------------------------- no model needed
def _entry(srcc, mae, mae_median, **kw):
    return {"n": 10, "srcc": srcc, "srcc_ci": None, "mae": mae, "mae_median": mae_median, **kw}


def test_scorer_targets_follow_the_numbers():
    table = {"factors": {"blur_day": _entry(0.86, 1.0, 2.0), "occlusion": _entry(0.9, 2.5, 2.0),
                         "fog": _entry(None, 0.1, 2.0), "rain": _entry(0.84, 1.0, 2.0)},
             "s_l": {"log_odds": _entry(0.9, 1.0, 2.0, c_l_range=[0.1, 0.9]),
                     "raw": _entry(0.95, 1.0, 2.0, c_l_range=[0.99, 1.0])},
             "dpcs": _entry(0.93, 1.01, 2.0)}
    met = {r["key"]: r["met"] for r in scorer_targets(table, "log_odds")}
    # SRCC 0.86 and MAE below the median answer's: met; MAE above it, undefined SRCC, SRCC 0.84: not met
    assert met == {"factor/blur_day": True, "factor/occlusion": False, "factor/fog": False, "factor/rain": False,
                   "s_l": True, "dpcs": False}  # DPCS MAE 1.01 > 1.0
    table["dpcs"]["mae"] = 1.0
    table["s_l"]["log_odds"]["srcc"] = 0.899
    met = {r["key"]: r["met"] for r in scorer_targets(table, "log_odds")}
    assert (met["dpcs"], met["s_l"]) == (True, False)
    assert {r["key"]: r["met"] for r in scorer_targets(table, "raw")}["s_l"] is True  # the route's own S_L row


def test_raw_c_l_wording_follows_the_measured_range():
    raw = {"srcc": None, "srcc_undefined": "constant prediction", "mae": 3.2, "mean_model_dpcs": 9.5}

    def words(lo, hi):
        a = {"raw_c_l": raw, "factor_table": {"s_l": {"raw": {"c_l_range": [lo, hi]}}}}
        return " ".join(_raw_c_l_lines(a, None))

    saturated = words(0.99991, 0.99999)
    assert "C_L between 0.9999 and 1.0000, so every image gets S_L = 10" in saturated
    assert "VACW weight 1 - C_L lies between 0.0000 and 0.0001" in saturated
    assert "undefined (constant prediction)" in saturated
    spread = words(0.24, 0.85)
    assert "S_L runs from 2 to 9" in spread and "every image" not in spread  # 2.4 -> 2, 8.5 -> 9 (halves up)
    assert "VACW weight 1 - C_L lies between 0.1500 and 0.7600" in spread
    assert _raw_c_l_lines({"raw_c_l": None}, None) == []


def _stage(name, calls, depends=(), sections=(), derived=None):
    def run(ctx):
        calls.append(name)
        ctx.path(f"{name}_x").write_text(name)
        return {"name": name}
    return Stage(name, name, run, (f"{name}_x",), depends, sections, derived)


def test_runner_skips_forces_and_follows_dependencies(tmp_path):
    calls: list[str] = []
    recipe = {"steps": 1}  # stands in for a setting read from a file (the recipe), not from the config
    stages = [_stage("a", calls), _stage("b", calls, depends=("a",)), _stage("c", calls, sections=("fusion",)),
              _stage("d", calls, derived=lambda cfg: dict(recipe))]

    def ctx(cfg=None):
        return StageContext(tmp_path, cfg or DemoConfig(), log=io.StringIO())

    def run(**kw):
        calls.clear()
        c = ctx(kw.pop("cfg", None))
        run_stages(stages, c, **kw)
        return list(calls), c

    assert run()[0] == ["a", "b", "c", "d"]
    assert run()[0] == []
    assert run(force=True)[0] == ["a", "b", "c", "d"]
    (tmp_path / "a_x").unlink()
    assert run()[0] == ["a", "b"]  # 'a' lost an output; 'b' depends on it; 'c' does not
    assert run(cfg=load_demo_config(overrides=["fusion.seed=3"]))[0] == ["c"]  # c's settings changed
    recipe["steps"] = 2
    assert run(cfg=load_demo_config(overrides=["fusion.seed=3"]))[0] == ["d"]  # d's derived settings changed
    calls_only, c = run(only=["b"], force=True)
    assert calls_only == ["b"] and c.results["a"] == {"name": "a"}  # recorded summaries stay available
    with pytest.raises(ValueError, match="unknown demo stage"):
        run(only=["nope"])


def test_config_is_strict():
    with pytest.raises(ConfigError, match="data.n_trian: unknown key"):
        load_demo_config(overrides=["data.n_trian=3"])
    with pytest.raises(ConfigError, match="heldout_seed must differ"):
        load_demo_config(overrides=["data.heldout_seed=0"])
    with pytest.raises(ConfigError, match="severity 12 outside"):
        load_demo_config(overrides=["real.severities=[12]"])
    cfg = load_demo_config(overrides=["data.n_train=40", "train.overrides=[run.max_steps=3]"])
    assert cfg.data.n_train == 40 and cfg.train.overrides == ["run.max_steps=3"]


def test_cli_bad_override_exits_2(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "fusion.n_link_area=2"]) == 2
    assert "fusion.n_link_area: unknown key" in capsys.readouterr().err
    assert main(["demo", "--out", str(tmp_path / "d"), "data.n_train"]) == 2
    assert main(["demo", "--out", str(tmp_path / "d"), "train.recipe=recipes/nope.yaml"]) == 2
    assert "recipes/nope.yaml: not found" in capsys.readouterr().err


def test_photo_inputs_are_checked(tmp_path):
    root = Path(__file__).resolve().parents[1] / "fixtures" / "real_images"
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg")
    with pytest.raises(ImageDecodeError, match="broken.jpg: cannot read image: cannot identify image file"):
        load_image(bad)
    image = np.asarray(load_image(root / "udacity_highway" / "test1.jpg", max_side=160))
    assert image.shape == (90, 160, 3)
    held = {p.id: p for p in heldout_photos(root)}
    frame = photo_frame(held["tusimple_lanenet/image/0000.jpg"], 160)  # the paint mask comes along
    assert frame.image.shape == (90, 160, 3) and frame.lane_mask is not None and frame.lane_mask.sum() > 50
    assert photo_frame(held["udacity_highway/test1.jpg"], 160).lane_mask is None  # no mask: horizon at 45%
    settings = load_demo_config(overrides=["real.degradations={smog: {operator: smog}}"]).real
    with pytest.raises(ValueError, match="real.degradations.smog: unknown degradation operator 'smog'"):
        make_images(settings, [held["udacity_highway/test1.jpg"]], tmp_path / "x")
    assert not (tmp_path / "x").exists()  # checked before anything is written


def test_replayed_confidences_leave_the_simulated_geometry_unchanged(tmp_path):
    """A replay of SimulatedConfidence's own values reproduces its table exactly (own random streams)."""
    from cleanmap_train.fusion import reproduce

    class Recording(SimulatedConfidence):
        seen: dict = {}

        def image_confidences(self, traversal, rng):
            c = super().image_confidences(traversal, rng)
            Recording.seen[traversal.local_map_id] = c
            return c

    root = Path(__file__).resolve().parents[1]
    kw = {"seed": 2, "n_link_areas": 1, "maps_per_area": 3, "images_per_map": 3, "plots": False}
    a = reproduce(root / MAP, tmp_path / "a", confidence_source=Recording(), **kw)
    b = reproduce(root / MAP, tmp_path / "b", confidence_source=ReplayConfidence(dict(Recording.seen)), **kw)
    assert a["rows"][0]["ame"] == b["rows"][0]["ame"] and a["rows"][0]["map_confidences"] == b["rows"][0]["map_confidences"]
    missing = Traversal("x", "x/m9", 0.5, 2, (0.5, 0.5))
    with pytest.raises(ValueError, match="no recorded confidences for traversal x/m9"):
        ReplayConfidence({}).image_confidences(missing, np.random.default_rng(0))


@pytest.mark.slow
def test_alignment_ranks_generic_peers_beside_the_model(demo_run):
    from cleanmap_train.evaluation.peers import PEERS

    out, status, _ = demo_run
    al = status["alignment"]["result"]
    assert set(al["peers"]) == {"human confidence", "human visibility"}
    vis = al["peers"]["human visibility"]
    assert vis["n"] == 12 and set(vis["peers"]) == set(PEERS) and set(vis["model"]) == {"S_L"}
    assert "## Lane-specific scoring against generic image measures" in (out / "alignment" / "report.md").read_text()
    real = json.loads((out / "alignment" / "real_peers.json").read_text())
    assert real["n_photos"] + real["n_without_mask"] == 2  # the real-photo stage's two held-out photos
    assert al["real_peers"]["n_photos"] == real["n_photos"]
    assert real["n_moderate_copies"] == sum(1 for r in real["per_image"] if "/s3/" in r["id"])  # fog at 3 and 9
    assert (out / "alignment" / "real_peers.md").read_text().startswith("# Real photos")
