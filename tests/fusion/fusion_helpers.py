"""Lane geometry shared by the fusion tests."""

import numpy as np

from cleanmap_train.fusion import LaneLine


def straight_lanes(offsets=(0.0, 3.5, 7.0, 10.5), length=60.0, n=25, prefix="L"):
    """Parallel straight lanes along x, centred on x = 0."""
    x = np.linspace(-length / 2, length / 2, n)
    return [LaneLine(f"{prefix}{i}", np.column_stack([x, np.full(n, o)])) for i, o in enumerate(offsets)]


def s_curve_lanes(offsets=(-3.5, 0.0, 3.5, 7.0), length=80.0, n=200):
    """Parallel lanes along an S-curve (the curvature pins the along-road translation)."""
    s = np.linspace(0, length, n)
    base = np.column_stack([s, 4 * np.sin(s / 15)])
    t = np.gradient(base, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    return [LaneLine(f"S{i}", base + o * nrm) for i, o in enumerate(offsets)]
