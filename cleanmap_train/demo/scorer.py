"""The demo run's exported model (``model/``) and the scorer opened on it (docs/method.md,
"Evaluation").

Every stage that scores with the run's model (held-out scoring, the real-photo stage, fusion)
opens it here; this module sits below them all, so none of them imports another stage's module
for it.
"""

from __future__ import annotations

from .runner import StageContext

#: The export stage's directory under the run (a deployable scorer directory).
MODEL_DIR = "model"


def open_scorer(ctx: StageContext, **overrides):
    """The exported scorer of this run (``model/``), with the demo's batch size (and ``overrides``
    of its stored scoring config, e.g. ``lane_clarity_logit="raw"``)."""
    from ..scoring import Scorer, ScoringConfig

    d = ctx.path(MODEL_DIR)
    config = ScoringConfig.for_directory(d, batch_size=ctx.config.score.batch_size, **overrides)
    return Scorer.from_pretrained(d, config=config)
