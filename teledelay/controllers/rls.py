"""Recursive least squares with the covariance update of the paper.

One kernel serves all three estimators of the proposed scheme: the master's and the
slave's robot parameters (eqs. 30-33) and the environment (eqs. 36-37). Each sees a
data equation ``y = Y theta`` with ``m`` outputs (the ``n`` joints, or the ``l`` axes of
the contact force) and updates::

    P_{k+1} = P_k - P_k Y^T (I + Y P_k Y^T)^-1 Y P_k                    (32), (33), (37)
    theta_{k+1} = theta_k + P_{k+1} Y^T (y - Y theta_k)                 (30), (31), (36)

For the environment, ``Theta_e`` (l x 2l; 2 x 4 in the paper's plane) is estimated row
by row with the shared covariance of eq. (37); that is this same update on
``vec(Theta_e)`` with the regressor ``Y = kron(I_l, chi_s^T)`` and the covariance
``kron(I_l, P_e)``, which the update keeps block-diagonal.

The prediction error ``y - Y theta_k`` equals ``Y (theta - theta_k)``; it takes the place
of ``-J^T z`` in (30)-(31), which it equals only for the implicit law (26)-(29) (D3 in
``docs/derivation.md``). The update satisfies Properties 2 and 3 of the paper: ``P_{k+1}^-1 = P_k^-1 + Y^T Y`` and
``Y P_{k+1} Y^T = (I + Y P_k Y^T)^-1 Y P_k Y^T``.
"""

from collections import namedtuple

import numpy as np

from .._jit import allocating_kernel, kernel
from ..linalg import solve_spd_rows, spd_inverse

__all__ = ["RLS", "make_rls", "rls_update", "rls_prediction_error"]

RLS = namedtuple("RLS", ["theta", "P", "PYt", "K", "err", "S", "L", "work"])
RLS.__doc__ = """An estimate ``theta`` (p,) of ``m`` outputs' data, its covariance ``P`` (p, p)
and workspace (``PYt``, ``K`` (p, m), ``err`` (m,), ``S``, ``L`` (m, m), ``work`` (p, p))."""

BLAS_FROM = 16
"""Estimators of more parameters than this run their products through BLAS (numpy's dot):
a 7-joint arm's 43 base parameters update in a few microseconds instead of a dozen. The
small ones (the paper's 5 robot and 8 environment parameters) keep the loops below,
whose order of operations the paper's results were computed with."""


def make_rls(theta0, p0, outputs=2):
    """Estimator of ``outputs``-output data, starting at ``theta0`` with covariance ``p0 I``."""
    theta = np.array(theta0, dtype=np.float64).ravel()
    n = theta.size
    m = int(outputs)
    return RLS(theta, float(p0) * np.eye(n), np.zeros((n, m)), np.zeros((n, m)), np.zeros(m),
               np.zeros((m, m)), np.zeros((m, m)),
               np.zeros((n, n)) if n > BLAS_FROM else np.zeros((1, 1)))


@kernel
def rls_prediction_error(est, Y, y, out):
    """``out = y - Y theta`` for a regressor ``Y`` (m, p)."""
    n = est.theta.size
    for i in range(Y.shape[0]):
        acc = y[i]
        for j in range(n):
            acc -= Y[i, j] * est.theta[j]
        out[i] = acc


@kernel
def rls_update(est, Y, y):
    """One step of eqs. (30)-(33) / (36)-(37) on the data ``y = Y theta``, in place."""
    theta, P, PYt, K, err, S = est.theta, est.P, est.PYt, est.K, est.err, est.S
    n = theta.size
    m = Y.shape[0]
    rls_prediction_error(est, Y, y, err)
    if n > BLAS_FROM:
        _rls_update_blas(est, Y)
        return
    # PYt = P Y^T  (n x m)
    for i in range(n):
        for c in range(m):
            acc = 0.0
            for j in range(n):
                acc += P[i, j] * Y[c, j]
            PYt[i, c] = acc
    # S = I + Y P Y^T (m x m), symmetric
    for a in range(m):
        for c in range(a, m):
            acc = 1.0 if a == c else 0.0
            for j in range(n):
                acc += Y[a, j] * PYt[j, c]
            S[a, c] = acc
            S[c, a] = acc
    # K = P Y^T S^-1 = P_{k+1} Y^T
    solve_spd_rows(S, PYt, K, est.L)
    for i in range(n):
        step = 0.0
        for c in range(m):
            step += K[i, c] * err[c]
        theta[i] += step
    # P <- P - K (P Y^T)^T, kept exactly symmetric
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for c in range(m):
                acc += K[i, c] * PYt[j, c]
            v = P[i, j] - acc
            P[i, j] = v
            P[j, i] = v


@allocating_kernel
def _rls_update_blas(est, Y):
    """The update of :func:`rls_update` with the products in BLAS (after the error)."""
    theta, P, PYt, K, err, S, W = est.theta, est.P, est.PYt, est.K, est.err, est.S, est.work
    n = theta.size
    m = Y.shape[0]
    np.dot(P, Y.T, PYt)
    np.dot(Y, PYt, S)
    for a in range(m):
        S[a, a] += 1.0
    spd_inverse(S, est.L)
    np.dot(PYt, S, K)
    for i in range(n):
        step = 0.0
        for c in range(m):
            step += K[i, c] * err[c]
        theta[i] += step
    np.dot(K, PYt.T, W)
    for i in range(n):  # P - K (P Y^T)^T, made exactly symmetric
        for j in range(i, n):
            v = P[i, j] - 0.5 * (W[i, j] + W[j, i])
            P[i, j] = v
            P[j, i] = v
