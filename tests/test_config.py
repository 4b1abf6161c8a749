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


def _alias_bomb(levels: int = 9, width: int = 9) -> str:
    """About 1 KB of YAML whose aliases expand to ``width ** levels`` leaves (9 ** 9: 387 million)."""
    lines = ["a0: &a0 [x]"]
    for k in range(1, levels + 1):
        lines.append(f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * width)}]")
    return "\n".join(lines) + f"\nn: *a{levels}\n"


def test_yaml_aliases_are_refused_naming_the_file_and_line(tmp_path):
    p = tmp_path / "bomb.yaml"
    p.write_text(_alias_bomb())
    assert len(p.read_bytes()) < 1100
    with pytest.raises(ConfigError) as err:
        load_config(Recipe, p)
    assert str(err.value) == (f"{p}: line 1: YAML anchors and aliases (&name, *name) are not read; "
                              "write the value out")
    p.write_text("name: x\nsteps: 3\ntags: *t\n")  # an alias alone (and a merge key) is refused too
    with pytest.raises(ConfigError, match=r"line 3: YAML anchors and aliases"):
        load_config(Recipe, p)
    with pytest.raises(ConfigError, match=r"override 'tags=\[&t a, \*t\]': line 1: YAML anchors"):
        apply_overrides({}, ["tags=[&t a, *t]"])


def test_a_config_error_quotes_at_most_300_characters_of_a_value(tmp_path):
    p = tmp_path / "long.yaml"
    p.write_text("name: x\nsteps: " + "y" * 600_000 + "\n")
    with pytest.raises(ConfigError) as err:
        load_config(Recipe, p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: steps: expected an integer, got str 'yyy")
    assert msg.endswith("... (600002 characters)") and len(msg) < 300 + len(str(p)) + 80


def test_save_yaml_writes_a_value_seen_twice_out_again(tmp_path):
    from cleanmap_train.config import load_yaml, save_yaml

    shared = [1, 2]
    save_yaml({"a": shared, "b": shared}, tmp_path / "s.yaml")
    assert "&" not in (tmp_path / "s.yaml").read_text()
    assert load_yaml(tmp_path / "s.yaml") == {"a": [1, 2], "b": [1, 2]}
