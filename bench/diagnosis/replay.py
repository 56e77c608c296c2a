"""Replay of the physics core over many windows and parameter sets at once.

The commands are the recorded ones, held over each sample as on the rig
(the bench's sampled-data convention); the plant is the core's
(:func:`hydroservo.plant.replay`, parallel over windows and sets).
"""
import numpy as np
from hydroservo import parameters as prm
from hydroservo.friction import presliding_state, sticks
from hydroservo.plant import LINE1, LINE2, replay, state_size

from .windows import BURN_IN

#: residual scales (what "one unit of gap" means per signal)
SIGMA_X = 1.0e-4   # m
SIGMA_P = 3.0e4    # Pa


def initial_states(win, P, delay=0, dz0=0.0):
    """(y0, mode0) of every window for plant vector P (state size of P).

    With LuGre friction the start deflection z0 is the steady or balancing
    one (:func:`hydroservo.friction.presliding_state`), plus ``dz0``.
    """
    n = state_size(P)
    K = win.K
    y = np.zeros((K, n))
    y[:, :4] = win.y0
    F = P[prm.A1] * win.y0[:, 2] - P[prm.A2] * win.y0[:, 3]
    hi = max(P[prm.FS_POS], P[prm.FC_POS])
    lo = -max(P[prm.FS_NEG], P[prm.FC_NEG])
    v = win.y0[:, 1]
    from .windows import V_REST
    mode = np.where(v > V_REST, 1, np.where(v < -V_REST, -1, 0))
    rest = mode == 0
    if sticks(P):
        mode[rest & (F > hi)] = 1
        mode[rest & (F < lo)] = -1
        y[mode == 0, 1] = 0.0
    else:                                   # no sticking: at rest, the force gives the direction
        mode[rest] = np.where(F[rest] >= 0.0, 1, -1)
    if P[prm.SPOOL_FN] > 0.0:
        y[:, 4] = win.u[:, win.u.shape[1] - win.W - 1 - delay]  # spool at the last command
    if P[prm.LUGRE_SIGMA0] > 0.0:
        vz = np.where(rest, 0.0, v)
        y[:, -1] = [presliding_state(P, vk, Fk) for vk, Fk in zip(vz, F)]
        y[:, -1] += dz0
    if P[prm.LINE_F] > 0.0:
        y[:, LINE1:LINE1 + prm.LINE_SEGMENTS] = win.y0[:, 2:3]
        y[:, LINE2:LINE2 + prm.LINE_SEGMENTS] = win.y0[:, 3:4]
        y[:, LINE1 + prm.LINE_SEGMENTS:LINE2] = (P[prm.A1] * y[:, 1])[:, None]
        y[:, LINE2 + prm.LINE_SEGMENTS:] = (-P[prm.A2] * y[:, 1])[:, None]
    return y, mode.astype(np.int64)


def predict(win, Ps, delays, n_sub, dz0=None):
    """Predictions (S, K, W, 4: x, v, p1, p2) for S plant vectors (same structure).

    ``dz0``: per set, an offset of the LuGre start deflection (for its sensitivity).
    """
    Ps = np.atleast_2d(Ps)
    S = Ps.shape[0]
    K, W = win.K, win.W
    y0s, modes, us = [], [], []
    for s in range(S):
        y0, mode = initial_states(win, Ps[s], delays[s], 0.0 if dz0 is None else dz0[s])
        y0s.append(y0)
        modes.append(mode)
        us.append(win.commands(delays[s]))
    out = replay(np.repeat(Ps, K, axis=0), np.concatenate(y0s), np.concatenate(modes),
                 np.concatenate(us), win.Ts, int(n_sub))
    return out.reshape(S, K, W, 4)


def residuals(win, pred):
    """Scaled output errors (S, K, W - BURN_IN, 3) of predictions against measurements."""
    meas = win.meas[None, :, BURN_IN:, :]
    r = np.empty(pred.shape[:2] + (win.W - BURN_IN, 3))
    r[..., 0] = (meas[..., 0] - pred[:, :, BURN_IN:, 0]) / SIGMA_X
    r[..., 1] = (meas[..., 1] - pred[:, :, BURN_IN:, 2]) / SIGMA_P
    r[..., 2] = (meas[..., 2] - pred[:, :, BURN_IN:, 3]) / SIGMA_P
    bad = ~np.isfinite(r)
    if bad.any():
        r[bad] = 1e3
    return r


#: perturbations of the window start state for its sensitivities (x0, v0)
_DSTATE = ((0, 1e-5), (1, 1e-4))


def state_sensitivities(win, P, delay, n_sub, return_base=False):
    """Sensitivity of each window's scaled outputs to its start x0 and v0.

    (K, W - BURN_IN, 3, 2): columns d r / d x0 and d r / d v0 by forward
    differences at the plant vector P.  The start state is estimated from
    noisy, quantised data; projecting these directions out of the residuals
    (:func:`project`) makes the gap blind to that estimate's error, to first
    order, instead of charging it to the model.
    """
    base = residuals(win, predict(win, P[None, :], [delay], n_sub))[0]
    cols = []
    for i, h in _DSTATE:
        w2 = type(win)(win.starts, win.trace, win.y0.copy(), win.u, win.meas, win.u_prev, win.Ts)
        w2.y0[:, i] += h
        r2 = residuals(w2, predict(w2, P[None, :], [delay], n_sub))[0]
        cols.append(-(r2 - base) / h)   # residual = meas - pred
    S = np.stack(cols, axis=-1)
    return (S, base) if return_base else S


def basis(S):
    """Orthonormal basis (K, N, m) of each window's start-state directions S (K, W', 3, m)."""
    K = S.shape[0]
    A = S.reshape(K, -1, S.shape[-1])
    scale = np.sqrt(np.sum(A ** 2, axis=1, keepdims=True)) + 1e-300
    Q, _ = np.linalg.qr(A / scale)
    return Q


def project_q(r, Q):
    """Residuals (S_sets, K, W', 3) minus their part in the span of the basis Q (from :func:`basis`)."""
    K = Q.shape[0]
    rr = r.reshape(r.shape[0], K, 1, -1)                    # (sets, K, 1, N)
    coef = rr @ Q[None]                                     # (sets, K, 1, m)
    out = rr - coef @ np.swapaxes(Q, 1, 2)[None]            # (sets, K, 1, N)
    return out.reshape(r.shape)


def project_extra(r, d):
    """Residuals (sets, K, W', 3) minus their part along one more direction per set and window.

    ``d`` (sets, K, W', 3): e.g. the sensitivity to the LuGre start deflection,
    already projected like ``r``.
    """
    rr = r.reshape(r.shape[0], r.shape[1], -1)
    dd = d.reshape(rr.shape)
    nn = np.einsum("skn,skn->sk", dd, dd)
    coef = np.einsum("skn,skn->sk", rr, dd) / np.where(nn > 1e-300, nn, np.inf)
    return (rr - coef[..., None] * dd).reshape(r.shape)


#: offset of the LuGre start deflection for its sensitivity, as a friction force (N)
DZ_FORCE = 50.0


def project(r, S):
    """Residuals (S_sets, K, W', 3) with each window's start-state directions removed."""
    if S is None:
        return r
    K = S.shape[0]
    A = S.reshape(K, -1, S.shape[-1])                      # (K, N, m)
    rr = r.reshape(r.shape[0], K, -1)                      # (sets, K, N)
    scale = np.sqrt(np.sum(A ** 2, axis=1, keepdims=True)) + 1e-300
    An = A / scale
    G = np.einsum("knm,knl->kml", An, An) + 1e-9 * np.eye(A.shape[-1])
    b = np.einsum("knm,skn->skm", An, rr)
    coef = np.linalg.solve(G[None], b[..., None])[..., 0]  # (sets, K, m)
    out = rr - np.einsum("knm,skm->skn", An, coef)
    return out.reshape(r.shape)


def gap(r):
    """The gap: RMS of the scaled residuals (per set)."""
    return np.sqrt(np.mean(r.reshape(r.shape[0], -1) ** 2, axis=1))
