"""Rows for the evaluation tests: predictions as `cleanmap score` writes them, human ratings.

A module of its own (not conftest.py) so that tests import it by a name no other test folder uses.
"""

import numpy as np

from cleanmap_train.confidence import confidence_scores


def make_rows(n=60, seed=0, noise=1):
    """Human factor scores and model rows derived from them with integer noise on two factors."""
    rng = np.random.default_rng(seed)
    human, pred = [], []
    for i in range(n):
        h = {"visibility": int(rng.integers(2, 11)), "blur_day": int(rng.integers(0, 6)),
             "occlusion": int(rng.integers(0, 6)), "degradation": int(rng.integers(0, 4))}
        m = dict(h)
        m["visibility"] = int(np.clip(h["visibility"] + rng.integers(-noise, noise + 1), 0, 10))
        m["blur_day"] = int(np.clip(h["blur_day"] + rng.integers(-noise, noise + 1), 0, 10))
        c = confidence_scores(m)
        human.append({"id": f"img{i:03d}", **h})
        pred.append({"id": f"img{i:03d}", "factors": m, "distributions": {}, "c_l": 0.5,
                     "visibility": m["visibility"], "gcs": float(c["gcs"]), "dpcs": float(c["dpcs"])})
    return pred, human
