"""Training of the scoring MLLM with accelerate (docs/method.md, "Training recipe of the paper"
and "Training on a CPU").

Public API: :func:`load_recipe` -> :class:`TrainRecipe`; :func:`train` (recipe, resume) ->
:class:`TrainResult`. ``python -m cleanmap_train.train`` / ``accelerate launch -m
cleanmap_train.train`` take the arguments of ``cleanmap train``.
"""

from .launch import train
from .recipe import TrainRecipe, expand_tasks, load_recipe
from .result import TrainResult

__all__ = ["TrainResult", "train", "TrainRecipe", "expand_tasks", "load_recipe"]
