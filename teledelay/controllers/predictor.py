"""The master's explicit predictor of the slave state, eqs. (43)-(45).

At sample ``k`` the master holds ``chi_s,k-d2`` (what the slave sent ``d2`` samples
ago) and must know ``chi_s,k+d1``, ``d = d1 + d2`` samples further on. The slave's
closed loop, with the PD (17) and the environment estimate (34), advances one sample
by the affine map

    chi -> A_i chi + b_i,   A_i = Phi - Gamma R^-1 (Theta_s + Theta_e_hat,i),
                            b_i = Gamma R^-1 Theta_s chi_m,i                      (43)

where ``i`` is the master sample whose state ``chi_m,i`` the slave uses (it arrives
``d1`` samples later). The prediction (45) is the composition of the last ``d``
maps, oldest first, applied to ``chi_s,k-d2``::

    chi_hat_s,k+d1 = (M_k-1 o M_k-2 o ... o M_k-d)(chi_s,k-d2)                    (45)

Composition of affine maps is associative, so the window is kept as a two-stack
queue (sliding-window aggregation): the older part as suffix compositions, the newer
part as one running composition. Each sample pushes one map and pops one; a push
costs one 4x4 product, a query two matrix-vector products, and once every ``d``
samples the newer part is turned into suffix compositions (``d`` products). The
cost per sample is therefore constant on average, whatever the delay, and no map is
ever inverted. :func:`rollout` is the direct ``O(d)`` evaluation, kept as reference.

A user that rewrites the maps held in place (the ``"contact"`` estimator re-rolls its
window when its estimate changes materially, ``docs/derivation.md``, section 4) finds
them with :func:`window_slot` and recomposes them with :func:`window_recompose`: the
rebuild of the suffix compositions the slide and the pop use, over all the maps held
(``d`` products), the same for the fixed window and the stamped queue.

With the packets' stamps (``controller.use_stamps``) the window's length follows the
age of the packet held: the maps from the sample the packet was sent at on. The same
queue then pushes one map per sample and pops from the front as many as the newer
packet's stamp has moved on (:func:`queue_push`, :func:`queue_pop_to`): every map is
pushed once and popped once, so the cost stays constant per sample on average. The
stamps give the age of what was received (the backward delay); the forward delay stays
the assumed one. A queue that fills (no newer packet for longer than its capacity, the
expected delays plus 1000 samples) drops its oldest map and counts it (the counter ``dropped``,
``metrics.json``'s ``predictor_dropped_maps``): the
prediction then starts later than the packet's stamp; a live station's watchdog has
tripped long before (``live.watchdog``, 0.1 s).
"""

from collections import namedtuple

import numpy as np

from .._jit import allocating_kernel, inline_kernel, kernel
from ..signals import Layout

__all__ = ["AffineWindow", "make_window", "window_fill", "window_slide", "window_apply",
           "rollout", "make_queue", "queue_fill", "queue_push", "queue_pop_to", "queue_length",
           "queue_front", "window_newest", "window_slot", "window_recompose", "COUNTERS",
           "dropped_maps"]

AffineWindow = namedtuple("AffineWindow", ["A", "b", "FA", "Fb", "BA", "Bb", "ctr", "tmpA",
                                           "tmpb"])
AffineWindow.__doc__ = """A window of ``d`` affine maps ``x -> A x + b`` on R^n.

A, b : (d, n, n), (d, n), the maps in a ring, the oldest at the counter ``start``
FA, Fb : suffix compositions of the older part (the front stack)
BA, Bb : composition of the newer part (the back stack), newest outermost
ctr : the counters, laid out as :data:`COUNTERS` (a window has the first three)
tmpA, tmpb : workspace
"""

COUNTERS = Layout([("start", 1), ("front", 1), ("back", 1), ("first", 1), ("dropped", 1)])
"""The counters ``ctr`` of a window: the ring slot of the oldest map (``start``), the maps
of the front and of the back stack (``front``, ``back``); a queue also keeps the sample
index of its oldest map (``first``) and the maps it dropped because it was full
(``dropped``)."""

# their offsets, constants of the kernels
_START, _FRONT, _BACK, _FIRST, _DROPPED = (COUNTERS.offset(name) for name in COUNTERS)
_WINDOW_COUNTERS = COUNTERS.offset("first")  # a fixed window has start, front, back


def make_window(d, n=4):
    """An empty window for ``d`` maps on ``R^n`` (fill it with :func:`window_fill`)."""
    if d < 1:
        raise ValueError("a prediction window needs at least one map")
    return AffineWindow(np.zeros((d, n, n)), np.zeros((d, n)), np.zeros((d, n, n)),
                        np.zeros((d, n)), np.eye(n), np.zeros(n),
                        np.zeros(_WINDOW_COUNTERS, dtype=np.int64), np.zeros((n, n)),
                        np.zeros(n))


@kernel
def _compose_into(A2, b2, A1, b1, outA, outb, tmpA, tmpb):
    """``out = (A2, b2) o (A1, b1) = (A2 A1, A2 b1 + b2)``; ``out`` may alias an input."""
    n = A1.shape[0]
    for i in range(n):
        acc = b2[i]
        for j in range(n):
            acc += A2[i, j] * b1[j]
            s = 0.0
            for m in range(n):
                s += A2[i, m] * A1[m, j]
            tmpA[i, j] = s
        tmpb[i] = acc
    for i in range(n):
        outb[i] = tmpb[i]
        for j in range(n):
            outA[i, j] = tmpA[i, j]


@inline_kernel
def _store_map(A_out, b_out, pos, A, b):
    """``A_out[pos] = A``, ``b_out[pos] = b``, element by element (no temporaries)."""
    n = b.shape[0]
    for i in range(n):
        b_out[pos, i] = b[i]
        for j in range(n):
            A_out[pos, i, j] = A[i, j]


@kernel
def _fill(w, A, b, count):
    """``count`` copies of ``(A, b)`` in the back part from slot 0; the front empty."""
    n = A.shape[0]
    for i in range(n):
        w.Bb[i] = 0.0
        for j in range(n):
            w.BA[i, j] = 1.0 if i == j else 0.0
    for k in range(count):
        _store_map(w.A, w.b, k, A, b)
        _compose_into(A, b, w.BA, w.Bb, w.BA, w.Bb, w.tmpA, w.tmpb)
    w.ctr[_START] = 0
    w.ctr[_FRONT] = 0
    w.ctr[_BACK] = count


@kernel
def window_fill(w, A, b):
    """Fill the whole window with copies of the map ``(A, b)``."""
    _fill(w, A, b, w.A.shape[0])


@kernel
def _rebuild_front(w):
    """Turn the back part (all the maps held, the front being empty) into suffix
    compositions; empty the back."""
    cap = w.A.shape[0]
    n = w.A.shape[1]
    count = w.ctr[_BACK]
    start = w.ctr[_START]
    newest = (start + count - 1) % cap
    _store_map(w.FA, w.Fb, newest, w.A[newest], w.b[newest])
    for off in range(count - 2, -1, -1):
        pos = (start + off) % cap
        nxt = (pos + 1) % cap
        _compose_into(w.FA[nxt], w.Fb[nxt], w.A[pos], w.b[pos], w.FA[pos], w.Fb[pos],
                      w.tmpA, w.tmpb)
    w.ctr[_FRONT] = count
    w.ctr[_BACK] = 0
    for i in range(n):
        w.Bb[i] = 0.0
        for j in range(n):
            w.BA[i, j] = 1.0 if i == j else 0.0


@kernel
def window_slide(w, A, b):
    """Drop the oldest map and append ``(A, b)`` as the newest."""
    d = w.A.shape[0]
    if w.ctr[_FRONT] == 0:
        _rebuild_front(w)
    pos = w.ctr[_START]  # the oldest slot becomes the newest
    w.ctr[_START] = (pos + 1) % d
    w.ctr[_FRONT] -= 1
    _store_map(w.A, w.b, pos, A, b)
    _compose_into(A, b, w.BA, w.Bb, w.BA, w.Bb, w.tmpA, w.tmpb)
    w.ctr[_BACK] += 1


@kernel
def window_apply(w, x, out):
    """``out = (composition of the window, oldest first)(x)``, eq. (45)."""
    n = x.size
    y = w.tmpb
    if w.ctr[_FRONT] > 0:
        s = w.ctr[_START]
        for i in range(n):
            acc = w.Fb[s, i]
            for j in range(n):
                acc += w.FA[s, i, j] * x[j]
            y[i] = acc
    else:
        for i in range(n):
            y[i] = x[i]
    for i in range(n):
        acc = w.Bb[i]
        for j in range(n):
            acc += w.BA[i, j] * y[j]
        out[i] = acc


@kernel
def window_slot(w, off):
    """The ring slot of the ``off``-th map held, oldest first (window or queue)."""
    return (w.ctr[_START] + off) % w.A.shape[0]


@kernel
def window_newest(w):
    """The ring slot of the newest map held (window or queue)."""
    return (w.ctr[_START] + w.ctr[_FRONT] + w.ctr[_BACK] - 1) % w.A.shape[0]


@kernel
def window_recompose(w):
    """Recompose all the maps held after they were rewritten in place (window or queue):
    they all become the front's suffix compositions, the back is emptied; one product
    per map, the rebuild the slide and the pop use."""
    w.ctr[_BACK] = w.ctr[_FRONT] + w.ctr[_BACK]
    w.ctr[_FRONT] = 0
    _rebuild_front(w)


# --------------------------------------------------------------------------- variable length



def make_queue(capacity, n=4):
    """An empty queue of at most ``capacity`` affine maps on ``R^n``, each labelled by the
    sample it was made at (:func:`queue_fill` before use). :func:`window_apply` applies
    it as it applies a window."""
    if capacity < 1:
        raise ValueError("a prediction queue needs room for at least one map")
    return AffineWindow(np.zeros((capacity, n, n)), np.zeros((capacity, n)),
                        np.zeros((capacity, n, n)), np.zeros((capacity, n)), np.eye(n),
                        np.zeros(n), np.zeros(COUNTERS.width, dtype=np.int64), np.zeros((n, n)),
                        np.zeros(n))


@kernel
def queue_fill(w, A, b, count, first):
    """Fill the queue with ``count`` copies of ``(A, b)``, for samples ``first, ...``."""
    _fill(w, A, b, count)
    w.ctr[_FIRST] = first
    w.ctr[_DROPPED] = 0


@kernel
def queue_length(w):
    """How many maps are held (window or queue)."""
    return w.ctr[_FRONT] + w.ctr[_BACK]


def dropped_maps(w):
    """The maps a queue dropped because it was full (0 for a fixed window)."""
    return int(w.ctr[_DROPPED]) if w.ctr.shape[0] > _DROPPED else 0


@kernel
def queue_front(w):
    """The sample index of the oldest map held."""
    return w.ctr[_FIRST]


@kernel
def _queue_pop(w):
    if w.ctr[_FRONT] == 0:
        _rebuild_front(w)
    w.ctr[_START] = (w.ctr[_START] + 1) % w.A.shape[0]
    w.ctr[_FRONT] -= 1
    w.ctr[_FIRST] += 1


@kernel
def queue_push(w, A, b):
    """Append ``(A, b)`` as the newest map; a full queue drops its oldest first."""
    cap = w.A.shape[0]
    if w.ctr[_FRONT] + w.ctr[_BACK] == cap:
        _queue_pop(w)
        w.ctr[_DROPPED] += 1
    pos = (w.ctr[_START] + w.ctr[_FRONT] + w.ctr[_BACK]) % cap
    _store_map(w.A, w.b, pos, A, b)
    _compose_into(A, b, w.BA, w.Bb, w.BA, w.Bb, w.tmpA, w.tmpb)
    w.ctr[_BACK] += 1


@kernel
def queue_pop_to(w, first):
    """Drop the maps made before sample ``first`` (at least one map is kept)."""
    while w.ctr[_FIRST] < first and w.ctr[_FRONT] + w.ctr[_BACK] > 1:
        _queue_pop(w)


@allocating_kernel
def rollout(A, b, x, out):
    """Direct evaluation: apply the maps ``(A[i], b[i])``, ``i = 0, 1, ...``, to ``x``."""
    n = x.size
    cur = x.copy()
    nxt = np.empty(n)
    for k in range(A.shape[0]):
        for i in range(n):
            acc = b[k, i]
            for j in range(n):
                acc += A[k, i, j] * cur[j]
            nxt[i] = acc
        cur[:] = nxt
    out[:] = cur
