"""The demo's settings: how big each stage of the end-to-end run is (the whole method of docs/method.md).

:class:`DemoConfig` is one typed config (strict: :func:`cleanmap_train.config.from_dict`), so
``cleanmap demo`` takes dotted ``key=value`` overrides (``data.n_train=40``) and an optional YAML.
The defaults are sized for ``make demo`` on two CPU cores: about 1.5 minutes of data generation,
the training time of ``recipes/tiny_cpu.yaml`` (about 8 minutes in two stages), a minute of scoring,
alignment and fusion. Relative paths resolve against the working directory first, then against
the repository root (the folder that holds ``recipes/`` and ``fixtures/``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..config import ConfigError, apply_overrides, from_dict, load_yaml, to_dict
from ..ray_cluster import ENGINES

#: The repository root of an editable install (cleanmap_train/demo/config.py -> ../../).
REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass
class DataSettings:
    """The synthetic training set and the held-out set (different seeds, same image size)."""

    n_train: int = 4000                  # synthetic training images (each gives one example per recipe task)
    train_seed: int = 0                  # generator seed of the training set
    n_heldout: int = 400                 # held-out synthetic images: the alignment report's data
    heldout_seed: int = 1                # a different seed: no held-out image is a training image
    mix: str = "balanced"                # generator mix of both sets (cleanmap_train.data.conditions.MIXES)
    real_per_photo: int = 8              # degraded copies of each real training photo (237 photos: 1,896 copies; 0: none)
    real_seed: int = 0                   # seed of those copies' degradations
    real_mix: str = "natural"            # their mix: one condition and few extras, so clean and mild copies are common
    real_paint_removed: bool = True      # also each training photo with its paint inpainted (visibility measured: 0)
    image_size: int | None = None        # None: the recipe architecture's input size (vision.image_size)
    num_proc: int = 2                    # worker processes that render (same bytes as one process)

    def __post_init__(self):
        for name in ("n_train", "n_heldout", "num_proc"):
            if getattr(self, name) < 1:
                raise ValueError(f"data.{name} must be >= 1, got {getattr(self, name)}")
        if self.real_per_photo < 0:
            raise ValueError(f"data.real_per_photo must be >= 0, got {self.real_per_photo}")
        from ..data.conditions import check_mix

        check_mix(self.mix)
        check_mix(self.real_mix)
        if self.train_seed == self.heldout_seed:
            raise ValueError(f"data.heldout_seed must differ from data.train_seed ({self.train_seed})")
        if self.image_size is not None and self.image_size < 16:
            raise ValueError(f"data.image_size must be >= 16 or null, got {self.image_size}")


@dataclass
class TrainSettings:
    """The training recipe the demo runs (``cleanmap train --config RECIPE`` semantics)."""

    recipe: str = "recipes/tiny_cpu.yaml"  # recipe YAML; data.path and run.output_dir are set by the demo
    # dotted recipe overrides; 1,000 prompt fine-tuning steps for the demo's larger real side (8 copies
    # and a paint-removed copy per photo; docs/results.md measures it against 800 steps and 4 copies)
    overrides: list[str] = field(default_factory=lambda: ["run.max_steps=1000"])


@dataclass
class ScoreSettings:
    """How the exported scorer is run on the held-out set, the real photos and the fusion images."""

    batch_size: int = 32                 # images per forward pass
    variant: str = "paper"               # DPCS/GCS formula: paper (|S_L - P|) or clamped (ours)
    # C_L from the lane-clarity prompt: "raw" = sigmoid(logit of "clear") as the paper writes it;
    # "log_odds" = sigmoid(logit "clear" - logit "unclear") (ours). The tiny random-init LLM puts
    # every logit far above 0, so raw C_L is ~1 on every image and VACW zeroes all factors.
    lane_clarity_logit: str = "log_odds"
    visibility_route: str = "c_l"        # S_L = round(10 C_L) (c_l, the paper's) or from the visibility prompt
    compare_raw_c_l: bool = True         # also score the held-out set with the raw C_L and report it beside

    def __post_init__(self):
        if self.batch_size < 1:
            raise ValueError(f"score.batch_size must be >= 1, got {self.batch_size}")
        if self.variant not in ("paper", "clamped"):
            raise ValueError(f"score.variant must be paper or clamped, got {self.variant!r}")
        if self.lane_clarity_logit not in ("raw", "log_odds"):
            raise ValueError(f"score.lane_clarity_logit must be raw or log_odds, got {self.lane_clarity_logit!r}")
        if self.visibility_route not in ("c_l", "distribution"):
            raise ValueError(f"score.visibility_route must be c_l or distribution, got {self.visibility_route!r}")


@dataclass
class RealPhotoSettings:
    """The real-photo check: held-out real photos (the fixed split of ``root/split.json``, see
    :mod:`cleanmap_train.data.real_split`), scored as they are and degraded at several severities.

    Photo ``i`` (in split order) gets, per degradation ``j``, ``copies_per_degradation`` copies;
    copy ``c`` uses severity ``severities[(i + j + c) % len(severities)]``, so every
    (degradation, severity) cell holds about ``n * copies / len(severities)`` photos and the cost
    stays at ``n * (1 + len(degradations) * copies)`` scored images.
    """

    root: str = "fixtures/real_images"   # the real fixtures and their split.json (data_cards/real_fixtures.md)
    degradations: dict[str, dict[str, str]] = field(default_factory=lambda: {  # name -> operator (+ its options)
        "night": {"operator": "night"}, "rain": {"operator": "rain"}, "fog": {"operator": "fog"},
        "glare": {"operator": "illumination", "mode": "over_exposure"}, "snow": {"operator": "snow"}})
    severities: list[int] = field(default_factory=lambda: [3, 4, 5, 6, 9])  # moderate (3-6) and heavy (9)
    copies_per_degradation: int = 1      # copies per (photo, degradation); len(severities) = every severity
    max_photos: int | None = None        # None: every held-out photo; N: N of them spread over the cameras
    max_side: int = 640                  # photos are resized to this longest side before degrading
    seed: int = 0                        # seed of the operators' random draws
    figure_columns: int = 6              # thumbnails per row of the per-photo figure

    def __post_init__(self):
        if not self.degradations:
            raise ValueError("real.degradations must name at least one degradation")
        for name, spec in self.degradations.items():
            if "/" in name or not name:
                raise ValueError(f"real.degradations: {name!r} is not a usable name (no '/', not empty)")
            if not isinstance(spec.get("operator"), str):
                raise ValueError(f"real.degradations.{name}: give the operator, e.g. {{operator: fog}}")
        if not self.severities:
            raise ValueError("real.severities must list at least one severity")
        for sev in self.severities:
            if not 1 <= sev <= 10:
                raise ValueError(f"real.severities: severity {sev} outside 1..10")
        if len(set(self.severities)) != len(self.severities):
            raise ValueError(f"real.severities: {self.severities} lists a severity twice")
        if not 1 <= self.copies_per_degradation <= len(self.severities):
            raise ValueError(f"real.copies_per_degradation must be in 1..{len(self.severities)}, "
                             f"got {self.copies_per_degradation}")
        if self.max_photos is not None and self.max_photos < 1:
            raise ValueError(f"real.max_photos must be >= 1 or null, got {self.max_photos}")
        if self.max_side < 32:
            raise ValueError(f"real.max_side must be >= 32, got {self.max_side}")
        if self.figure_columns < 1:
            raise ValueError(f"real.figure_columns must be >= 1, got {self.figure_columns}")


@dataclass
class AlignmentSettings:
    """The alignment report on the held-out set (oracle labels stand in for human ratings)."""

    bootstrap_resamples: int = 1000      # paired bootstrap of SRCC and MAE
    seed: int = 0                        # bootstrap seed

    def __post_init__(self):
        if self.bootstrap_resamples < 1:
            raise ValueError(f"alignment.bootstrap_resamples must be >= 1, got {self.bootstrap_resamples}")


@dataclass
class FusionSettings:
    """The fusion reproduction on the Lanelet2 fixture map with the trained scorer's confidences."""

    map: str = "fixtures/real_maps/lanelet2_karlsruhe/mapping_example.osm"
    seed: int = 0                        # seed of link-area choice, prior changes and simulated maps
    n_link_areas: int = 6                # as the paper
    maps_per_area: int = 5               # local maps (traversals) per link area
    images_per_map: int = 10             # images per traversal, each rendered and scored by the model
    engine: str = "serial"               # where link areas are fused: serial, or ray (a local Ray; confidences are drawn first)
    reference: bool = True               # also run the idealised SimulatedConfidence for comparison

    def __post_init__(self):
        for name in ("n_link_areas", "maps_per_area", "images_per_map"):
            if getattr(self, name) < 1:
                raise ValueError(f"fusion.{name} must be >= 1, got {getattr(self, name)}")
        if self.engine not in ENGINES:
            raise ValueError(f"fusion.engine must be one of {list(ENGINES)}, got {self.engine!r}")


@dataclass
class DeploySettings:
    """The deploy stage (:mod:`.deploy_stage`): a student distilled from the exported model, in ONNX,
    beside its teacher. Sized to take at most about 2 minutes of ``make demo`` on two cores: the
    student shares the teacher's tower, so its training images' tokens are the train stage's cache and
    the teacher runs from them once per image."""

    enabled: bool = True                 # false: no student (the stage writes a report saying so)
    recipe: str = "recipes/distill_student.yaml"  # the distillation recipe; the demo sets teacher, data and sizes
    steps: int = 1000                    # distillation steps of the head (docs/deployment.md: agreement by steps and images)
    batch_size: int = 64                 # training images per step
    max_train_rows: int = 7000           # training images the teacher scores once into its cache (all of the demo's 6,158)
    overrides: list[str] = field(default_factory=list)  # dotted recipe overrides, e.g. ["distill.kd_ratio=0.5"]
    quantize: bool = True                # also the static int8 ONNX form (calibrated on the real fixture photos)
    timing_images: int = 64              # held-out images timed at batch 1 and batch 32 (teacher and students)
    threads: int = 1                     # intra-op threads of every form while timed
    train_threads: int = 2               # intra-op threads of the teacher's cache fill and the head's training

    def __post_init__(self):
        for name in ("steps", "batch_size", "max_train_rows", "timing_images", "threads", "train_threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"deploy.{name} must be >= 1, got {getattr(self, name)}")


@dataclass
class DemoConfig:
    """The whole demo run (see the module docstring)."""

    data: DataSettings = field(default_factory=DataSettings)
    train: TrainSettings = field(default_factory=TrainSettings)
    score: ScoreSettings = field(default_factory=ScoreSettings)
    real: RealPhotoSettings = field(default_factory=RealPhotoSettings)
    alignment: AlignmentSettings = field(default_factory=AlignmentSettings)
    fusion: FusionSettings = field(default_factory=FusionSettings)
    deploy: DeploySettings = field(default_factory=DeploySettings)


def load_demo_config(path: str | Path | None = None, overrides: list[str] | None = None) -> DemoConfig:
    """Defaults, updated by a YAML file (optional) and dotted ``key=value`` overrides (strict)."""
    data = load_yaml(path) if path is not None else {}
    return from_dict(DemoConfig, apply_overrides(data, overrides or []), source=str(path or "demo settings"))


def resolve_path(path: str | Path) -> Path:
    """A config path: as given if it exists (relative to the working directory), else under the
    repository root; raises ``ConfigError`` naming both places when it is in neither."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    q = REPO_ROOT / p
    if q.exists():
        return q
    raise ConfigError(f"{p}: not found (looked in {Path.cwd()} and {REPO_ROOT})")


def section_dict(config: DemoConfig, *names: str) -> dict:
    """The plain-data form of some sections (what a stage records to know whether to rerun)."""
    full = to_dict(config)
    return {n: full[n] for n in names}
