"""Recursive least squares with the covariance update of the paper.

One kernel serves all three estimators of the proposed scheme: the master's and the
slave's robot parameters (eqs. 30-33) and the environment (eqs. 36-37). Each sees a
data equation ``y = Y theta`` with two outputs (two joints, or the two axes of the
contact force) and updates::

    P_{k+1} = P_k - P_k Y^T (I + Y P_k Y^T)^-1 Y P_k                    (32), (33), (37)
    theta_{k+1} = theta_k + P_{k+1} Y^T (y - Y theta_k)                 (30), (31), (36)

For the environment, ``Theta_e`` (2 x 4) is estimated row by row with the shared
covariance of eq. (37); that is this same update on ``vec(Theta_e)`` with the
regressor ``Y = kron(I_2, chi_s^T)`` and the covariance ``kron(I_2, P_e)``, which the
update keeps block-diagonal.

The prediction error ``y - Y theta_k`` equals ``Y (theta - theta_k)``; it takes the place
of ``-J^T z`` in (30)-(31), which it equals only for the implicit law (26)-(29) (D3 in
``docs/derivation.md``). The update satisfies Properties 2 and 3 of the paper: ``P_{k+1}^-1 = P_k^-1 + Y^T Y`` and
``Y P_{k+1} Y^T = (I + Y P_k Y^T)^-1 Y P_k Y^T``.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel

__all__ = ["RLS", "make_rls", "rls_update", "rls_prediction_error"]

RLS = namedtuple("RLS", ["theta", "P", "PYt", "K", "err"])
RLS.__doc__ = """An estimate ``theta`` (p,), its covariance ``P`` (p, p) and workspace."""


def make_rls(theta0, p0):
    """Estimator starting at ``theta0`` with covariance ``p0 * I``."""
    theta = np.array(theta0, dtype=np.float64).ravel()
    n = theta.size
    return RLS(theta, float(p0) * np.eye(n), np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(2))


@kernel
def rls_prediction_error(est, Y, y, out):
    """``out = y - Y theta`` for a two-output regressor ``Y`` (2, p)."""
    n = est.theta.size
    for i in range(2):
        acc = y[i]
        for j in range(n):
            acc -= Y[i, j] * est.theta[j]
        out[i] = acc


@kernel
def rls_update(est, Y, y):
    """One step of eqs. (30)-(33) / (36)-(37) on the data ``y = Y theta``, in place."""
    theta, P, PYt, K, err = est.theta, est.P, est.PYt, est.K, est.err
    n = theta.size
    rls_prediction_error(est, Y, y, err)
    # PYt = P Y^T  (n x 2)
    for i in range(n):
        for c in range(2):
            acc = 0.0
            for j in range(n):
                acc += P[i, j] * Y[c, j]
            PYt[i, c] = acc
    # S = I + Y P Y^T (2 x 2), then its inverse
    s00 = 1.0
    s01 = 0.0
    s11 = 1.0
    for j in range(n):
        s00 += Y[0, j] * PYt[j, 0]
        s01 += Y[0, j] * PYt[j, 1]
        s11 += Y[1, j] * PYt[j, 1]
    det = s00 * s11 - s01 * s01
    i00 = s11 / det
    i01 = -s01 / det
    i11 = s00 / det
    # K = P Y^T S^-1 = P_{k+1} Y^T
    for i in range(n):
        a = PYt[i, 0]
        b = PYt[i, 1]
        K[i, 0] = a * i00 + b * i01
        K[i, 1] = a * i01 + b * i11
    for i in range(n):
        theta[i] += K[i, 0] * err[0] + K[i, 1] * err[1]
    # P <- P - K (P Y^T)^T, kept exactly symmetric
    for i in range(n):
        for j in range(i, n):
            v = P[i, j] - (K[i, 0] * PYt[j, 0] + K[i, 1] * PYt[j, 1])
            P[i, j] = v
            P[j, i] = v
