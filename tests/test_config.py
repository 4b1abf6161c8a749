from dataclasses import dataclass, field
from typing import Literal

import pytest

from cleanmap_train.config import ConfigError, apply_overrides, from_dict, load_config, to_dict


@dataclass
class Optim:
    lr: float = 1e-5
    betas: tuple[float, float] = (0.9, 0.999)


@dataclass
class Recipe:
    name: str
    steps: int = 10
    precision: Literal["fp32", "bf16"] = "fp32"
    optim: Optim = field(default_factory=Optim)
    tags: list[str] = field(default_factory=list)


def test_roundtrip_and_overrides(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text("name: x\noptim:\n  lr: 0.001\n")
    cfg = load_config(Recipe, p, ["steps=5", "optim.betas=[0.8, 0.9]", "precision=bf16"])
    assert cfg.steps == 5 and cfg.optim.lr == 0.001 and cfg.optim.betas == (0.8, 0.9)
    assert from_dict(Recipe, to_dict(cfg)) == cfg


@pytest.mark.parametrize("data,needle", [
    ({"name": "x", "stepz": 3}, "stepz: unknown key"),
    ({"name": "x", "optim": {"lrr": 1}}, "optim.lrr: unknown key"),
    ({"name": "x", "steps": "ten"}, "steps: expected an integer"),
    ({"name": "x", "steps": True}, "steps: expected an integer"),
    ({"name": "x", "precision": "fp8"}, "precision: 'fp8' is not one of"),
    ({"steps": 3}, "name: required key is missing"),
])
def test_strict_errors_name_the_key(data, needle):
    with pytest.raises(ConfigError, match=needle):
        from_dict(Recipe, data)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml"):
        load_config(Recipe, tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("name: x\nsteps: [1\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_config(Recipe, p)
    p.write_text("name: x\nbogus: 1\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: bogus"):
        load_config(Recipe, p)
    with pytest.raises(ConfigError, match="expected dotted.key=value"):
        apply_overrides({}, ["novalue"])
