"""The sliding window of affine maps behind the predictor (43)-(45)."""

import numpy as np
import pytest

from teledelay.controllers.predictor import (make_queue, make_window, queue_fill, queue_front,
                                             queue_length, queue_pop_to, queue_push, rollout,
                                             window_apply, window_fill, window_slide)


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


def test_five_seconds_each_way_at_1_khz():
    """d = 10000 maps of the real slave model (43), with a drifting estimate and input."""
    from teledelay.controllers.fictitious import make_design, slave_model_matrix

    rng = np.random.default_rng(5)
    design = make_design(0.1, 5.0, 0.001, 20.0, 2.0)
    d = 10000
    w = make_window(d)
    A0 = np.ascontiguousarray(slave_model_matrix(design, np.zeros((2, 4))))
    window_fill(w, A0, np.zeros(4))
    As = [A0] * d
    bs = [np.zeros(4)] * d
    out, ref = np.zeros(4), np.zeros(4)
    checks = {0, 1, 777, d - 1, d, d + 1, 2 * d + 13}
    for step in range(2 * d + 14):
        if step in checks:
            x = rng.normal(size=4)
            window_apply(w, x, out)
            rollout(np.array(As[-d:]), np.array(bs[-d:]), x, ref)
            assert np.max(np.abs(out - ref)) <= 1e-9 * max(np.max(np.abs(ref)), 1e-3), step
        theta_e = np.array([[30.0, 0, 1.0, 0], [0, 0, 0, 0]]) * rng.uniform(0, 1)
        A = np.ascontiguousarray(slave_model_matrix(design, theta_e))
        b = design.Gamma_Rinv @ design.Theta_s @ rng.normal(0, 0.1, 4)
        window_slide(w, A, b)
        As.append(A)
        bs.append(b)


@pytest.mark.parametrize("capacity, seed", [(1, 0), (5, 1), (64, 2), (400, 3)])
def test_a_queue_of_varying_length_equals_the_direct_rollout_of_the_maps_it_holds(capacity,
                                                                                  seed):
    """With the packets' stamps the window starts at the sample the held packet was sent
    at: each sample one map is pushed and the front is popped to the packet's stamp,
    which moves on by 0, 1 or many samples (jitter, loss). A full queue drops its oldest
    map."""
    rng = np.random.default_rng(seed)
    A0, b0 = random_map(rng)
    start = min(capacity, 10)
    q = make_queue(capacity)
    queue_fill(q, A0, b0, start, -start)
    held = [(-start + i, A0, b0) for i in range(start)]  # (sample, A, b)
    out, ref = np.zeros(4), np.zeros(4)
    stamp = -start
    for k in range(6 * capacity + 20):
        stamp = min(stamp + int(rng.choice([0, 0, 1, 1, 1, 2, 7])), k - 1)
        queue_pop_to(q, stamp)
        while held[0][0] < stamp and len(held) > 1:
            held.pop(0)
        assert queue_length(q) == len(held) and queue_front(q) == held[0][0]
        x = rng.normal(size=4)
        window_apply(q, x, out)
        rollout(np.array([h[1] for h in held]), np.array([h[2] for h in held]), x, ref)
        assert np.max(np.abs(out - ref)) <= 1e-9 * max(np.max(np.abs(ref)), 1.0), k
        A, b = random_map(rng)
        queue_push(q, A, b)
        held.append((k, A, b))
        if len(held) > capacity:
            held.pop(0)


@pytest.mark.parametrize("stamped", [False, True])
def test_maps_rewritten_in_place_and_recomposed_equal_the_direct_rollout(stamped):
    """window_recompose after rewriting every map held (window_slot), mid-way through the
    two stacks, as the contact estimator's re-roll does."""
    from teledelay.controllers.predictor import window_newest, window_recompose, window_slot

    rng = np.random.default_rng(11)
    d = 9
    A0, b0 = random_map(rng)
    if stamped:
        w = make_queue(d + 6)
        queue_fill(w, A0, b0, d, -d)
    else:
        w = make_window(d)
        window_fill(w, A0, b0)
    for step in range(d + 4):  # the front and the back both hold maps
        A, b = random_map(rng)
        if stamped:
            queue_push(w, A, b)
            queue_pop_to(w, step - d + 2)
        else:
            window_slide(w, A, b)
        assert np.array_equal(w.A[window_newest(w)], A)
    held = int(queue_length(w)) if stamped else d
    new = [random_map(rng) for _ in range(held)]
    for off, (A, b) in enumerate(new):
        w.A[window_slot(w, off)] = A
        w.b[window_slot(w, off)] = b
    window_recompose(w)
    x, out, ref = rng.normal(size=4), np.zeros(4), np.zeros(4)
    window_apply(w, x, out)
    rollout(np.array([A for A, _ in new]), np.array([b for _, b in new]), x, ref)
    assert np.max(np.abs(out - ref)) <= 1e-9 * max(np.max(np.abs(ref)), 1.0)
    A, b = random_map(rng)  # and the window slides on from there
    window_slide(w, A, b) if not stamped else (queue_push(w, A, b), queue_pop_to(w, 10 ** 6))
    new = new[1:] + [(A, b)] if not stamped else [(A, b)]
    window_apply(w, x, out)
    rollout(np.array([A for A, _ in new]), np.array([b for _, b in new]), x, ref)
    assert np.max(np.abs(out - ref)) <= 1e-9 * max(np.max(np.abs(ref)), 1.0)
