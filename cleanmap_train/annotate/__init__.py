"""Human ratings with Label Studio (docs/annotation.md): the scorer's answers to raters, their
ratings back into the fleet-annotation schema (docs/method.md, "Visibility factors", "Evaluation").

* :mod:`.config`: the labeling config from the factor registry (one 0..10 ``Number`` per factor
  of a factor set with the paper's prompt as its header, the lane clarity, the scene description);
* :mod:`.tasks`: Label Studio tasks from ``cleanmap score`` rows, the factor scores as predictions,
  ordered by the uncertainty of the answer distributions when asked;
* :mod:`.push`: a Label Studio project filled with the tasks through its REST API (the client,
  over ``urllib``, in :mod:`.label_studio`), each step done only when the project lacks it;
* :mod:`.export`: Label Studio's JSON and JSON-MIN exports read task by task, in bounded memory;
* :mod:`.ratings`: the ratings as fleet-annotation rows, one per image and rater, merged into an
  output folder (a second import of the same export adds nothing);
* :mod:`.agreement`: the raters' agreement, Krippendorff's alpha per factor.

Nothing here needs Label Studio installed (its files are JSON and XML, its API HTTP); the round
trip with a real server is ``make test-annotate``.
"""
