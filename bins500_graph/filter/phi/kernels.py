"""Compiled propagation of the phi model: compensated NED strapdown at IMU rate, the covariance on
the covariance grid, the output trajectory (the chunk scheme of :mod:`bins500_graph.filter.kernels`).

References
----------
Savage, P. G. (1998). Strapdown inertial navigation integration algorithm design, parts 1 and 2.
J. Guidance, Control, and Dynamics 21(1), 19-28; 21(2), 208-221.
Groves, P. D. (2013), sections 3.2.3 and 14.2.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bins500_graph.filter.kernels import ACC_DTH, compensate_chunk, output_due, propagate_covariance, shift_history
from bins500_graph.filter.phi.error_model import fill_F, radii_nb
from bins500_graph.strapdown.kernels import quat_to_R_nb
from bins500_graph.strapdown.ned import NAV_Q, propagate


@njit(cache=True)
def propagate_segment(nav, hist_dth, hist_dv, dtheta, dv, dt, i0, i1, A_g, b_g, A_a, b_a,
                      P, Qc, index, mg_pairs, ma_pairs, drift, method_id, cov_every, acc, F,
                      work_dth, work_dv, work_out, out_every, out_idx, out_nav, out_sd, n_out):
    """Run IMU samples ``i0 .. i1-1``; returns the new number of output rows.

    Parameters
    ----------
    nav : (10,) ndarray  state at the end of sample ``i0 - 1`` (``strapdown.ned.NAV_*``); in place
    hist_dth, hist_dv : (2, 3) ndarray  the two previous compensated increments, newest last; in place
    dtheta, dv : (N, 3) ndarray  calibrated increments [rad], [m/s] in ``b``
    dt : (N,) ndarray [s]
    A_g, A_a : (3, 3) ndarray  ``(I + E_hat)^-1`` of the residual scale/misalignment estimates
    b_g, b_a : (3,) ndarray  residual bias estimates [rad/s], [m/s^2]
    P, Qc, F : (n, n) ndarray  covariance (in place), continuous noise PSD, work matrix (the last F)
    index, mg_pairs, ma_pairs, drift : state layout and drift model (:mod:`bins500_graph.filter.sensors`)
    method_id : int  ``strapdown.ned.METHOD_IDS`` value
    cov_every : int  covariance grid step [samples]
    acc : (4,) ndarray  accumulators (``ACC_*``: ``sum R_nb dtheta`` in NED), in place
    work_dth, work_dv, work_out : (cov_every, 3), (cov_every, 3), (cov_every, 10) work arrays
    out_every : int  output grid step [samples], a multiple of ``cov_every``
    out_idx, out_nav, out_sd : output rows (sample index, nav (10,), sqrt(diag P) (n,))
    n_out : int  rows already written
    """
    k = i0
    while k < i1:
        k_end, T, sum_dth, sum_dv = compensate_chunk(dtheta, dv, dt, k, i1, cov_every, A_g, b_g, A_a, b_a, acc,
                                                     work_dth, work_dv)
        m = k_end - k
        # the Earth-rate observation's gyro integral, resolved with the attitude at the chunk start
        d_n = quat_to_R_nb(nav[NAV_Q]) @ sum_dth
        for a in range(3):
            acc[ACC_DTH + a] += d_n[a]
        propagate(nav, work_dth[:m], work_dv[:m], dt[k:k_end], method_id, hist_dth, hist_dv, work_out[:m])
        nav[:] = work_out[m - 1]
        shift_history(hist_dth, hist_dv, work_dth, work_dv, m)
        if T > 0.0:
            fill_F(F, nav, sum_dth / T, sum_dv / T, index, mg_pairs, ma_pairs, drift)
            propagate_covariance(P, F, Qc, T)
        if output_due(k_end, out_every, n_out, out_idx):
            out_idx[n_out] = k_end - 1
            out_nav[n_out, :] = nav
            for a in range(P.shape[0]):
                out_sd[n_out, a] = np.sqrt(max(P[a, a], 0.0))
            n_out += 1
        k = k_end
    return n_out


Q0 = NAV_Q.start  # the quaternion's first index in the navigation state


@njit(cache=True)
def inject_nav(nav, dx, i_pos, i_vel, i_att):
    """The navigation part of :meth:`PhiModel.inject <bins500_graph.filter.phi.model.PhiModel.inject>` in place:
    ``nav -= dx`` (position NED metres to lat, lon, h; velocity), ``q = Exp(phi) q`` renormalised, scalar part
    non-negative.  The numpy reference's operations in its order (``base.transform.rotvec_to_quat``,
    ``quat_multiply``; the quaternion norm by the BLAS dot like ``numpy.linalg.norm``), so the same bits."""
    lat, h = nav[0], nav[2]
    r_m, r_n = radii_nb(lat)
    nav[0] = lat - dx[i_pos] / (r_m + h)
    nav[1] = nav[1] - dx[i_pos + 1] / ((r_n + h) * np.cos(lat))
    nav[2] = h + dx[i_pos + 2]
    for k in range(3):
        nav[3 + k] = nav[3 + k] - dx[i_vel + k]
    px, py, pz = dx[i_att], dx[i_att + 1], dx[i_att + 2]
    angle = np.sqrt((px * px + py * py) + pz * pz)  # numpy's norm along an axis: add.reduce of the squares
    half = 0.5 * angle
    if angle < 1e-6:
        k = 0.5 - angle * angle / 48.0
    else:
        k = np.sin(half) / angle
    pw, px, py, pz = np.cos(half), px * k, py * k, pz * k
    qw, qx, qy, qz = nav[Q0], nav[Q0 + 1], nav[Q0 + 2], nav[Q0 + 3]
    q = np.empty(4)
    q[0] = pw * qw - px * qx - py * qy - pz * qz
    q[1] = pw * qx + px * qw + py * qz - pz * qy
    q[2] = pw * qy - px * qz + py * qw + pz * qx
    q[3] = pw * qz + px * qy - py * qx + pz * qw
    norm = np.sqrt(np.dot(q, q))
    sign = 1.0
    if not q[0] / norm >= 0:
        sign = -1.0
    for i in range(4):
        nav[Q0 + i] = sign * (q[i] / norm)


@njit(cache=True)
def quat_to_R_normalised(q):
    """:func:`bins500_graph.base.transform.quat_to_R` of one quaternion (wxyz), compiled: normalised first
    (numpy's norm along an axis: the squares summed in order), then :func:`quat_to_R_nb`'s products (the
    same bits)."""
    norm = np.sqrt(((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3])
    return quat_to_R_nb(np.array([q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm]))
