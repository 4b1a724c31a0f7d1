"""The fictitious end-effector controllers of sections 3.2 and 4.2.

With the local controllers in place each end effector is the impedance
``M xdd + B xd = f``. Sampled with a zero-order hold at period ``T`` and stacked for
the ``l`` axes of the task (2 or 3) with ``chi = [x, xd]`` (``2 l``)::

    chi_m,k+1 = Phi chi_m,k + Gamma (f_h,k - f_m,k)                     (15)
    chi_s,k+1 = Phi chi_s,k + Gamma R^-1 (f_s,k - f_e,k)                (16)

The slave force is the PD (17) on the delayed master state, and the master force is
chosen so that ``f_s,k+1 = R f_h,k-d1``; derived from (15)-(17) (derivation D4-D5)::

    f_m,k = Theta_gamma^-1 Theta_phi (chi_m,k - chi_s,k+d1)
            + (I - Theta_gamma^-1 R) f_h,k + R^-1 f_e,k+d1

with ``Theta_gamma = Theta_s Gamma`` and ``Theta_phi = Theta_s (Phi - Gamma R^-1 Theta_s)``.
The future slave state and contact force come from a predictor (``predictor.py``).

This module holds the design matrices (computed once, in Python) and the per-sample
laws shared by the ``adaptive`` and ``fixed`` controllers.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from .local import xd_index

__all__ = ["Design", "impedance_discretization", "make_design", "slave_pd_force",
           "master_force", "master_impedance_acceleration", "slave_impedance_acceleration",
           "slave_model_matrix"]

Design = namedtuple(
    "Design",
    ["m", "b", "R", "Phi", "Gamma", "Gamma_Rinv", "Theta_s", "Theta_gamma_inv", "Theta_phi",
     "dt", "zoh", "phi22", "gamma2"],
)
Design.__doc__ = """Design of the fictitious controllers for one sampling period.

m, b : desired end-effector mass (kg) and damping (N s/m)
R : force scale (the slave impedance is R M, R B and f_s -> R f_h)
Phi (2l, 2l), Gamma (2l, l) : zero-order-hold model of M xdd + B xd = f, eqs. (15)-(16)
Gamma_Rinv (2l, l) : Gamma R^-1
Theta_s (l, 2l) : [K_s I, B_s I], the slave PD gains of eq. (17)
Theta_gamma_inv (l, l) : (Theta_s Gamma)^-1
Theta_phi (l, 2l) : Theta_s (Phi - Gamma R^-1 Theta_s), eq. (19)
dt : sampling period T, s
zoh : 1 when the local laws demand the acceleration of the sampled impedance
    (``controller.local_law = "zoh"``), 0 for the paper's continuous one (13)-(14)
phi22, gamma2 : the velocity row of ``Phi``, ``Gamma`` on one axis, ``e^{-bT/m}`` and
    ``(1 - e^{-bT/m}) / b``
"""

LOCAL_LAWS = ("paper", "zoh")
"""What acceleration the local laws demand: the impedance (13)-(14) at the sampling
instant (the paper), or the one that makes the sampled arm follow the zero-order-hold
discretisation of the impedance over the period, ``((Phi22 - 1) xd_k + Gamma2 f_k) / T``."""


def impedance_discretization(m, b, dt, l=2):
    """``Phi`` (2l x 2l) and ``Gamma`` (2l x l) of ``m xdd + b xd = f`` on ``l`` axes, ZOH.

    ``Phi = exp(A T)`` and ``Gamma = int_0^T exp(A s) ds B`` with
    ``A = [[0, I], [0, -b/m I]]``, ``B = [[0], [I/m]]``, from one matrix exponential
    of the augmented matrix ``[[A, B], [0, 0]] T`` (Van Loan).
    """
    a = np.zeros((3 * l, 3 * l))
    a[0:l, l:2 * l] = np.eye(l)
    a[l:2 * l, l:2 * l] = -(b / m) * np.eye(l)
    a[l:2 * l, 2 * l:3 * l] = np.eye(l) / m
    import scipy.linalg  # on use: SciPy takes a third of a second to import

    e = scipy.linalg.expm(a * dt)
    return np.ascontiguousarray(e[0:2 * l, 0:2 * l]), np.ascontiguousarray(e[0:2 * l, 2 * l:3 * l])


def make_design(m, b, dt, ks, bs, R=1.0, l=2, local_law="paper"):
    """Design matrices for impedance ``(m, b)``, period ``dt``, slave PD ``(ks, bs)``, ``l`` axes,
    and the acceleration the local laws demand (:data:`LOCAL_LAWS`)."""
    if local_law not in LOCAL_LAWS:
        raise ValueError(f"local_law must be one of {', '.join(LOCAL_LAWS)}")
    phi, gamma = impedance_discretization(m, b, dt, l)
    theta_s = np.hstack([ks * np.eye(l), bs * np.eye(l)])
    gamma_rinv = gamma / R
    theta_gamma = theta_s @ gamma  # Theta_gamma = Theta_s Gamma, defined after (19)
    theta_phi = theta_s @ (phi - gamma_rinv @ theta_s)  # Theta_phi, defined after (19)
    return Design(float(m), float(b), float(R), phi, gamma, np.ascontiguousarray(gamma_rinv),
                  theta_s, np.ascontiguousarray(np.linalg.inv(theta_gamma)),
                  np.ascontiguousarray(theta_phi), float(dt), LOCAL_LAWS.index(local_law),
                  float(phi[l, l]), float(gamma[l, 0]))


def slave_model_matrix(design, theta_e):
    """``Phi_e = Phi - Gamma R^-1 (Theta_s + Theta_e)``, the slave loop of eq. (22), D6."""
    return design.Phi - design.Gamma_Rinv @ (design.Theta_s + np.asarray(theta_e))


@kernel
def slave_pd_force(design, chi_m_delayed, chi_s, out):
    """``f_s,k = Theta_s (chi_m,k-d1 - chi_s,k)``, eq. (17)."""
    ts = design.Theta_s
    for i in range(ts.shape[0]):
        acc = 0.0
        for j in range(ts.shape[1]):
            acc += ts[i, j] * (chi_m_delayed[j] - chi_s[j])
        out[i] = acc


@kernel
def master_force(design, chi_m, chi_s_future, f_h, f_h_target, f_e_future, out, v):
    """The master force of eqs. (21)/(25)/(46) as derived (D4-D5).

    ``f_m = Theta_gamma^-1 Theta_phi (chi_m - chi_s_future) + f_h
    - Theta_gamma^-1 R f_h_target + R^-1 f_e_future``. ``f_h_target`` is the hand
    force the slave is to reproduce one sample after it arrives: ``f_h`` itself for
    the paper's law, or its low-passed value (key ``force_filter``). ``v`` (l,) is
    scratch.
    """
    tgi = design.Theta_gamma_inv
    tphi = design.Theta_phi
    R = design.R
    l = tphi.shape[0]
    # v = Theta_phi (chi_m - chi_s_future) - R f_h_target
    for i in range(l):
        acc = -R * f_h_target[i]
        for j in range(2 * l):
            acc += tphi[i, j] * (chi_m[j] - chi_s_future[j])
        v[i] = acc
    for i in range(l):
        acc = 0.0
        for c in range(l):
            acc += tgi[i, c] * v[c]                     # Theta_gamma^-1 (...)   (46), D4
        out[i] = (acc + f_h[i]                          # + I f_h               (46), D4
                  + f_e_future[i] / R)                  # + R^-1 f_e,k+d1       (21), D5


@kernel
def master_impedance_acceleration(design, chi_m, f_h, f_m, out):
    """``xdd = M^-1 (f_h - f_m - B xd_m)``, the master impedance (13); with
    ``design.zoh``, ``((Phi22 - 1) xd_m + Gamma2 (f_h - f_m)) / T``, the acceleration
    that, held over the period, gives the next velocity of the sampled impedance."""
    l = out.shape[0]
    if design.zoh:
        for i in range(l):
            out[i] = ((design.phi22 - 1.0) * chi_m[xd_index(l, i)]
                      + design.gamma2 * (f_h[i] - f_m[i])) / design.dt
        return
    for i in range(l):
        out[i] = (f_h[i] - f_m[i] - design.b * chi_m[xd_index(l, i)]) / design.m


@kernel
def slave_impedance_acceleration(design, chi_s, f_s, f_e, out):
    """``xdd = (R M)^-1 (f_s - f_e - R B xd_s)``, the slave impedance (14); with
    ``design.zoh`` its sampled form, as for the master, on ``(f_s - f_e) / R``."""
    l = out.shape[0]
    if design.zoh:
        for i in range(l):
            out[i] = ((design.phi22 - 1.0) * chi_s[xd_index(l, i)]
                      + design.gamma2 * (f_s[i] - f_e[i]) / design.R) / design.dt
        return
    for i in range(l):
        out[i] = ((f_s[i] - f_e[i]) / design.R - design.b * chi_s[xd_index(l, i)]) / design.m
