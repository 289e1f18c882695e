"""Compiled pieces every error model's propagation kernel is made of.

An error model's ``propagate_segment`` runs the IMU samples ``[i0, i1)`` in numba, in chunks that
end on the covariance grid (every ``cov_every`` samples, global index) or at ``i1``.  Per chunk it

1. compensates the increments with the filter's sensor-error estimates, ``u = A (raw - b dt)``,
   ``A = (I + E_hat)^-1``, and sums them (:func:`compensate_chunk`, shared);
2. advances its navigation state with its mechanization (model-specific), then shifts the
   two-sample increment history (:func:`shift_history`, shared);
3. propagates ``P`` over the chunk with the chunk-mean rate and specific force
   (:func:`propagate_covariance`, shared, with the model's ``F`` and ``Q_c``), so ``P`` is current
   at each measurement epoch;
4. accumulates the gyro integral of the Earth-rate observation (``acc``, :data:`ACC_DTH`,
   :data:`ACC_T`) and writes the output trajectory on a fixed grid of samples
   (:func:`output_due`).

The Python loop therefore runs once per measurement epoch (1 Hz GNSS: 3,600 per hour).

Discretisation over ``T`` (Groves eq. 3.33 and 3.45, second order)::

    Phi = I + F T + (F T)^2 / 2,       Q_d = (Phi Q_c Phi^T + Q_c) T / 2

References
----------
Savage, P. G. (1998). Strapdown inertial navigation integration algorithm design, parts 1 and 2.
J. Guidance, Control, and Dynamics 21(1), 19-28; 21(2), 208-221.
Groves, P. D. (2013), sections 3.2.3 and 14.2.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# accumulator slots of `acc`: the rotated gyro increments (3, in the model's reference axes) since the
# caller last reset them, and their time (1)
ACC_DTH, ACC_T, ACC_SIZE = 0, 3, 4


@njit(cache=True)
def compensate_chunk(dtheta, dv, dt, k, i1, cov_every, A_g, b_g, A_a, b_a, acc, work_dth, work_dv):
    """Compensate the samples of the chunk that starts at ``k`` into ``work_dth``, ``work_dv``.

    The chunk ends at the next covariance grid point (a multiple of ``cov_every``) or at ``i1``.
    Adds the chunk's time to ``acc[ACC_T]``.

    Returns
    -------
    k_end : int  first sample after the chunk
    T : float  chunk length [s]
    sum_dth, sum_dv : (3,) ndarray  sums of the compensated increments [rad], [m/s]
    """
    k_end = min(i1, (k // cov_every + 1) * cov_every)
    T = 0.0
    sum_dth = np.zeros(3)
    sum_dv = np.zeros(3)
    for j in range(k_end - k):
        s = k + j
        x0 = dtheta[s, 0] - b_g[0] * dt[s]
        x1 = dtheta[s, 1] - b_g[1] * dt[s]
        x2 = dtheta[s, 2] - b_g[2] * dt[s]
        y0 = dv[s, 0] - b_a[0] * dt[s]
        y1 = dv[s, 1] - b_a[1] * dt[s]
        y2 = dv[s, 2] - b_a[2] * dt[s]
        for a in range(3):
            work_dth[j, a] = A_g[a, 0] * x0 + A_g[a, 1] * x1 + A_g[a, 2] * x2
            work_dv[j, a] = A_a[a, 0] * y0 + A_a[a, 1] * y1 + A_a[a, 2] * y2
            sum_dth[a] += work_dth[j, a]
            sum_dv[a] += work_dv[j, a]
        T += dt[s]
    acc[ACC_T] += T
    return k_end, T, sum_dth, sum_dv


@njit(cache=True)
def shift_history(hist_dth, hist_dv, work_dth, work_dv, m):
    """The two latest compensated increments of a chunk of ``m`` samples into ``hist_*`` (2, 3), newest last."""
    if m >= 2:
        hist_dth[0, :] = work_dth[m - 2]
        hist_dv[0, :] = work_dv[m - 2]
    else:
        hist_dth[0, :] = hist_dth[1, :]
        hist_dv[0, :] = hist_dv[1, :]
    hist_dth[1, :] = work_dth[m - 1]
    hist_dv[1, :] = work_dv[m - 1]


@njit(cache=True)
def output_due(k_end, out_every, n_out, out_idx):
    """Whether the chunk ending before sample ``k_end`` writes output row ``n_out`` (and still can)."""
    return k_end % out_every == 0 and n_out < out_idx.shape[0]


@njit(cache=True)
def propagate_covariance(P, F, Qc, T):
    """``P <- Phi P Phi^T + Q_d`` over ``T`` [s] with the second-order transition; returns Phi."""
    n = P.shape[0]
    FT = F * T
    Phi = np.eye(n) + FT + 0.5 * (FT @ FT)
    store_symmetric(P, Phi @ P @ Phi.T + 0.5 * (Phi @ Qc @ Phi.T + Qc) * T)
    return Phi


@njit(cache=True)
def store_symmetric(P, Pn):
    """``P <- (Pn + Pn^T) / 2`` (n, n), in place (keeps a covariance symmetric against round-off)."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i, n):
            s = 0.5 * (Pn[i, j] + Pn[j, i])
            P[i, j] = s
            P[j, i] = s


@njit(cache=True)
def mounted_R_vb(R_vb, pitch, yaw):
    """``Exp([0, pitch, yaw]) R_vb`` (3, 3): the recorded IMU-to-vehicle rotation with the mounting correction
    (rotation vector in vehicle axes, Rodrigues; :meth:`bins500_graph.filter.sensors.Compensation.R_vb`)."""
    angle = np.sqrt(pitch * pitch + yaw * yaw)
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -yaw, pitch
    K[1, 0], K[2, 0] = yaw, -pitch
    if angle < 1e-12:
        E = np.eye(3) + K
    else:
        E = np.eye(3) + np.sin(angle) / angle * K + (1.0 - np.cos(angle)) / (angle * angle) * (K @ K)
    return E @ R_vb


@njit(cache=True)
def skew_into(S, v):
    """``S <- [v x]`` (3, 3), in place."""
    S[0, 0] = S[1, 1] = S[2, 2] = 0.0
    S[0, 1], S[0, 2] = -v[2], v[1]
    S[1, 0], S[1, 2] = v[2], -v[0]
    S[2, 0], S[2, 1] = -v[1], v[0]
