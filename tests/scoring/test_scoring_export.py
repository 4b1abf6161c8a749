"""``export_checkpoint`` / ``cleanmap export``: self-contained directories, parity, merge refusal."""

import json

import numpy as np
import pytest

from cleanmap_train.cli import main
from cleanmap_train.scoring import Scorer, ScoringConfig, export_checkpoint
from cleanmap_train.scoring.export import ExportError, is_quantized, probe_images, resolve_checkpoint
from cleanmap_train.scoring.loaders import read_model_config

pytestmark = pytest.mark.slow


def test_export_round_trip_with_adapter(checkpoint, ten_model, tmp_path, road_images):
    out = tmp_path / "deploy"
    cfg = ScoringConfig(factors_set="clear_day", variant="clamped")
    report = export_checkpoint(checkpoint, out, scoring_config=cfg, device="cpu")
    assert report["parity"]["passed"] and report["parity"]["max_abs_delta_p"] <= 1e-4
    assert read_model_config(out)["model_type"] == "cleanmap_mllm"
    assert (out / "tokenizer" / "tokenizer.json").is_file()
    assert json.loads((out / "scoring_config.json").read_text())["variant"] == "clamped"
    assert all(w.endswith(".safetensors") for w in report["weights"]) and len(report["weights"]) >= 4
    assert not list(tmp_path.glob("*.export-tmp"))
    # the export opens with nothing else and scores a real photo like the checkpoint's model
    exported = Scorer.from_pretrained(out, device="cpu")
    assert exported.config.variant == "clamped" and exported.config.factor_keys == cfg.factor_keys
    (a,) = exported.score_images(road_images[:1])
    (b,) = Scorer(ten_model, cfg, device="cpu").score_images(road_images[:1])
    assert a["factors"] == b["factors"]
    for k in a["distributions"]:
        np.testing.assert_allclose(a["distributions"][k], b["distributions"][k], atol=1e-4)
    with pytest.raises(ExportError, match="not empty"):
        export_checkpoint(checkpoint, out)


def test_cli_export_merge_lora_then_score(checkpoint, tmp_path, capsys):
    out = tmp_path / "merged"
    assert main(["export", "--checkpoint", str(checkpoint), "--out", str(out), "--merge-lora", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["merge_lora"] and report["parity"]["max_abs_delta_p"] <= 1e-4
    cfg = read_model_config(out)
    assert cfg["weights"]["adapter"] is None and not (out / "adapter").exists()  # LoRA merged in
    assert main(["score", "--model", str(out), "--images", str(tmp_path / "none"), "--out",
                 str(tmp_path / "s.jsonl")]) == 2  # a bad --images is a usage error, not a crash
    probe_dir = tmp_path / "probe"
    probe_dir.mkdir()
    for i, im in enumerate(probe_images(2)):
        im.save(probe_dir / f"p{i}.png")
    assert main(["score", "--model", str(out), "--images", str(probe_dir), "--out", str(tmp_path / "s.jsonl"),
                 "--factors-set", "clear_day", "--no-progress"]) == 0
    rows = [json.loads(line) for line in (tmp_path / "s.jsonl").read_text().splitlines()]
    assert [r["id"] for r in rows] == ["p0.png", "p1.png"] and all(r["distributions"]["visibility"][10] > 0.9 for r in rows)


class ConstantScorer:
    """A registered stand-in model type: fixed distributions read from its directory's ``p.json``."""

    def __init__(self, directory, config):
        self.config, self.p = config, json.loads((directory / "p.json").read_text())

    def pixel_values(self, images):
        return len(images)

    def distributions(self, n):
        return {"visibility": np.tile(self.p, (n, 1))}, np.full(n, 0.5)


def test_parity_failure_leaves_nothing(tmp_path, capsys, monkeypatch):
    from cleanmap_train.scoring import register_scorer

    register_scorer("test_constant", lambda d, cfg, device: ConstantScorer(d, cfg), replace=True)
    src = tmp_path / "const"
    src.mkdir()
    (src / "config.json").write_text(json.dumps({"model_type": "test_constant"}))
    (src / "p.json").write_text(json.dumps([1 / 11] * 11))
    (src / "model.safetensors").write_bytes(b"")
    ok = export_checkpoint(src, tmp_path / "ok", scoring_config=ScoringConfig(factors_set=("visibility",)))
    assert ok["parity"]["passed"] and ok["parity"]["max_abs_delta_p"] == 0.0
    out = tmp_path / "never"
    assert main(["export", "--checkpoint", str(src), "--out", str(out), "--tolerance", "-1"]) == 2
    assert "tolerance must be >= 0" in capsys.readouterr().err  # refused before any work
    # the copy that was written scores differently from its source: the parity check fails
    (src / "p.json").write_text(json.dumps([0.5] + [0.05] * 10))
    from cleanmap_train.scoring import export as export_module

    reference = export_module._probe_distributions
    calls = []

    def drifting(scorer, images):
        probs, c_l = reference(scorer, images)
        calls.append(1)
        return ({k: v + 0.01 * (len(calls) > 1) for k, v in probs.items()}, c_l)

    monkeypatch.setattr(export_module, "_probe_distributions", drifting)
    assert main(["export", "--checkpoint", str(src), "--out", str(out), "--tolerance", "1e-4"]) == 1
    assert "parity check failed" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob("*.export-tmp"))


def test_checkpoint_resolution_and_quantized_merge_refusal(checkpoint, ten_model, tmp_path, monkeypatch):
    assert resolve_checkpoint(checkpoint) == checkpoint / "model"
    assert resolve_checkpoint(checkpoint / "model") == checkpoint / "model"
    with pytest.raises(ExportError, match="no config.json"):
        resolve_checkpoint(tmp_path)
    assert not is_quantized(ten_model.llm)
    import cleanmap_train.scoring.export as export_mod

    monkeypatch.setattr(export_mod, "is_quantized", lambda llm: True)  # stands in for a 4-bit base
    with pytest.raises(ExportError, match="quantized"):
        export_checkpoint(checkpoint, tmp_path / "q", merge_lora=True, device="cpu")
    assert not (tmp_path / "q").exists()
