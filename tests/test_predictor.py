"""The sliding window of affine maps behind the predictor (43)-(45)."""

import numpy as np
import pytest

from teledelay.controllers.predictor import (make_window, rollout, window_apply, window_fill,
                                             window_slide)


def random_map(rng, n=4):
    A = np.eye(n) + 0.05 * rng.normal(size=(n, n))
    return A, rng.normal(size=n)


@pytest.mark.parametrize("d", [1, 2, 7, 64, 300])
def test_window_equals_the_direct_rollout_on_random_maps(d):
    rng = np.random.default_rng(d)
    A0, b0 = random_map(rng)
    w = make_window(d)
    window_fill(w, A0, b0)
    maps_A = [A0] * d
    maps_b = [b0] * d
    out = np.zeros(4)
    ref = np.zeros(4)
    for step in range(3 * d + 5):
        x = rng.normal(size=4)
        window_apply(w, x, out)
        rollout(np.array(maps_A[-d:]), np.array(maps_b[-d:]), x, ref)
        scale = max(np.max(np.abs(ref)), 1.0)
        assert np.max(np.abs(out - ref)) <= 1e-9 * scale, step
        A, b = random_map(rng)
        window_slide(w, A, b)
        maps_A.append(A)
        maps_b.append(b)


def test_rollout_applies_oldest_first():
    A1, b1 = np.diag([2.0, 1, 1, 1]), np.array([1.0, 0, 0, 0])
    A2, b2 = np.diag([1.0, 1, 1, 1]), np.array([0.0, 0, 0, 0])
    A2[0, 0] = 3.0
    out = np.zeros(4)
    rollout(np.array([A1, A2]), np.array([b1, b2]), np.array([1.0, 0, 0, 0]), out)
    assert out[0] == 3.0 * (2.0 * 1.0 + 1.0)
