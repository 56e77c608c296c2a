"""The closed loop of the independent emulator: the bench's controller on this plant.

Sampled-data convention of the lab (the same as the bench's): at t_k = k Ts
the acquisition delivers x, p1, p2, the controller under test
(:func:`hydroservo.controller.control`, with the scenario's settings and the
*nominal* rig as its model) computes u_k from them and the references of
:func:`hydroservo.trajectory.evaluate`, and u_k is held over [t_k, t_k+1) (after
the spool's dead time).  The plant runs ``n_sub`` fine RK4 steps per sample.

Acquisition chain per channel, on the fine grid: the transducer (position:
play between rod and transducer, a nonlinearity along the stroke; pressure:
tap at the cylinder port or in the valve manifold, a snubber lag), an optional
2nd-order anti-alias low-pass, a fractional transport delay (linear
interpolation of the fine-grid history), then at the sample gain, offset,
noise, mains hum, clipping at the output range and the converter's step.
"""
import math

import numpy as np
from hydroservo.closed_loop import COLUMNS
from hydroservo.controller import N_CSTATE, S_FD, S_VHAT, control
from hydroservo.trajectory import evaluate

from .jit import kernel
from .layout import (
    A1,
    A2,
    F_GMS,
    FR_MODEL,
    LINE_ON,
    N_GMS,
    N_Y,
    P1,
    P2,
    S_BACKLASH,
    S_DELAY,
    S_G1,
    S_G2,
    S_GX,
    S_O1,
    S_O2,
    S_OX,
    S_P_HI,
    S_P_LO,
    S_QP,
    S_QX,
    S_SNUB_TAU,
    S_TAP,
    S_X_HI,
    S_X_LO,
    S_XNL_AMP,
    S_XNL_LEN,
    S_XNL_PHASE,
    SPOOL_DEAD,
    V,
    X,
)
from .plant import N_HIST, new_work, step, update_gms, valve_ports

N_COLUMNS = len(COLUMNS)
#: ring buffer length of the line and acquisition histories (fine steps)
N_RING = 512


@kernel
def _quantise(v, q):
    return v if q <= 0.0 else np.round(v / q) * q


@kernel
def _record_history(H, m, t, y, u_old, u_new, t_sw, P):
    pa, pb, qa, qb, q1, q2, _ = valve_ports(t, y, u_old, u_new, t_sw, P)
    r = m % H.shape[0]
    H[r, 0] = pa
    H[r, 1] = qa
    H[r, 2] = y[P1]
    H[r, 3] = -q1
    H[r, 4] = pb
    H[r, 5] = qb
    H[r, 6] = y[P2]
    H[r, 7] = -q2
    return pa, pb


@kernel
def simulate_into(rec, truth, P, S, Pc, Pt, y, n_sub, Ts, aa, noise, hum):
    """Run len(rec) samples of the closed loop from plant state y.

    rec: (n, N_COLUMNS) record rows (hydroservo.closed_loop.COLUMNS); truth: (n, 4)
    of valve-end pressures and the spool opening state; aa: anti-alias filter
    (Ad 2x2, Bd 2 as a 2x3 array; Ad = 0 for none); noise (n, 3); hum (n, 2).
    """
    n = rec.shape[0]
    h = Ts / n_sub
    H = np.zeros((N_RING, N_HIST))
    Aq = np.zeros((N_RING, 3))
    work = new_work()
    cs = np.zeros(N_CSTATE)
    ref = np.zeros(7)
    gstick = np.ones(N_GMS, dtype=np.bool_)
    filt = np.zeros((3, 2))
    snub = np.zeros(2)
    use_aa = aa[0, 0] != 0.0 or aa[0, 1] != 0.0
    a_sn = math.exp(-h / S[S_SNUB_TAU]) if S[S_SNUB_TAU] > 0.0 else 0.0
    dead = P[SPOOL_DEAD]
    D = S[S_DELAY] * n_sub
    hybrid = int(P[FR_MODEL]) == 0
    # initial mode and histories at rest
    mode = 0
    u_old = 0.0
    pa, pb = _record_history(H, 0, 0.0, y, 0.0, 0.0, 0.0, P)
    xb = y[X]
    m = 0

    def_sensor = np.zeros(3)

    for k in range(n):
        t = k * Ts
        if m == 0:
            # acquisition state at rest
            tap = int(S[S_TAP]) == 1 and int(P[LINE_ON]) != 0
            def_sensor[0] = xb + S[S_XNL_AMP] * math.sin(2.0 * math.pi * xb / S[S_XNL_LEN] + S[S_XNL_PHASE])
            def_sensor[1] = pa if tap else y[P1]
            def_sensor[2] = pb if tap else y[P2]
            snub[0] = def_sensor[1]
            snub[1] = def_sensor[2]
            for c in range(3):
                filt[c, 0] = def_sensor[c]
                filt[c, 1] = 0.0
                Aq[0, c] = def_sensor[c]
        # sample: fractional transport delay on the fine-grid history
        s = m - D
        vals = np.zeros(3)
        if s <= 0.0:
            for c in range(3):
                vals[c] = Aq[0, c] if m < N_RING else Aq[(m + 1) % N_RING, c]
        else:
            i = int(math.floor(s))
            f = s - i
            for c in range(3):
                vals[c] = (1.0 - f) * Aq[i % N_RING, c] + f * Aq[(i + 1) % N_RING, c]
        xm = min(max(S[S_GX] * vals[0] + S[S_OX] + noise[k, 0], S[S_X_LO]), S[S_X_HI])
        p1m = min(max(S[S_G1] * vals[1] + S[S_O1] + noise[k, 1] + hum[k, 0], S[S_P_LO]), S[S_P_HI])
        p2m = min(max(S[S_G2] * vals[2] + S[S_O2] + noise[k, 2] + hum[k, 1], S[S_P_LO]), S[S_P_HI])
        xm = _quantise(xm, S[S_QX])
        p1m = _quantise(p1m, S[S_QP])
        p2m = _quantise(p2m, S[S_QP])
        evaluate(t, Pt, ref)
        u = control(xm, p1m, p2m, ref, Pc, cs)
        r = rec[k]
        r[0] = t
        r[1] = u
        r[2] = xm
        r[3] = p1m
        r[4] = p2m
        r[5] = y[X]
        r[6] = y[V]
        r[7] = y[P1]
        r[8] = y[P2]
        r[9] = y[P1] * P[A1] - y[P2] * P[A2]
        for i in range(7):
            r[10 + i] = ref[i]
        r[17] = cs[S_VHAT]
        r[18] = cs[S_FD]
        truth[k, 0] = pa
        truth[k, 1] = pb
        truth[k, 2] = y[4]
        truth[k, 3] = y[F_GMS] + y[F_GMS + 1] + y[F_GMS + 2] + y[F_GMS + 3]
        t_sw = t + dead
        for j in range(n_sub):
            tj = t + j * h
            v_prev = y[V]
            mode = step(tj, y, h, mode, gstick, u_old, u, t_sw, P, H, m, work)
            if not hybrid:
                update_gms(y, gstick, v_prev, y[X], P)
            m += 1
            pa, pb = _record_history(H, m, tj + h, y, u_old, u, t_sw, P)
            # transducers on the fine grid
            x = y[X]
            bl = S[S_BACKLASH]
            if x - xb > 0.5 * bl:
                xb = x - 0.5 * bl
            elif x - xb < -0.5 * bl:
                xb = x + 0.5 * bl
            tap = int(S[S_TAP]) == 1 and int(P[LINE_ON]) != 0
            sx = xb + S[S_XNL_AMP] * math.sin(2.0 * math.pi * xb / S[S_XNL_LEN] + S[S_XNL_PHASE])
            s1 = pa if tap else y[P1]
            s2 = pb if tap else y[P2]
            snub[0] = a_sn * snub[0] + (1.0 - a_sn) * s1
            snub[1] = a_sn * snub[1] + (1.0 - a_sn) * s2
            inp = (sx, snub[0], snub[1])
            ri = m % N_RING
            for c in range(3):
                if use_aa:
                    z0 = filt[c, 0]
                    z1 = filt[c, 1]
                    filt[c, 0] = aa[0, 0] * z0 + aa[0, 1] * z1 + aa[0, 2] * inp[c]
                    filt[c, 1] = aa[1, 0] * z0 + aa[1, 1] * z1 + aa[1, 2] * inp[c]
                    Aq[ri, c] = filt[c, 0]
                else:
                    Aq[ri, c] = inp[c]
        u_old = u
    return mode


def anti_alias_matrices(wn, zeta, h):
    """ZOH discretisation (step h) of the low-pass wn^2/(s^2 + 2 zeta wn s + wn^2): [[Ad | Bd]]."""
    if wn <= 0.0:
        return np.zeros((2, 3))
    from scipy.linalg import expm
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 0] = -wn * wn
    M[1, 1] = -2.0 * zeta * wn
    M[1, 2] = wn * wn
    E = expm(M * h)
    return np.ascontiguousarray(E[:2, :3])


def simulate(P, S, Pc, Pt, y0, n_samples, Ts, n_sub=40, aa=(0.0, 0.7), noise=None, hum=None):
    """One closed-loop run: (record (n, len(COLUMNS)), truth (n, 4), final state)."""
    rec = np.zeros((n_samples, N_COLUMNS))
    truth = np.zeros((n_samples, 4))
    y = np.zeros(N_Y)
    y[:len(y0)] = y0
    noise = np.zeros((n_samples, 3)) if noise is None else np.ascontiguousarray(noise, float)
    hum = np.zeros((n_samples, 2)) if hum is None else np.ascontiguousarray(hum, float)
    A = anti_alias_matrices(aa[0], aa[1], Ts / n_sub)
    simulate_into(rec, truth, np.asarray(P, float), np.asarray(S, float), np.asarray(Pc, float),
                  np.asarray(Pt, float), y, int(n_sub), float(Ts), A, noise, hum)
    return rec, truth, y
