"""Trajectory + controller + plant in process, one scenario or many at once.

The same kernels as the FMUs, and the same master convention (README,
"Sampled-data convention"): at sample t_k = k*Ts the sensors are read, the
controller computes u_k from them and the references at t_k, and the plant
integrates [t_k, t_k+1) with u_k held.  Row k of a record holds the samples
at t_k and u_k.

Sensors (rig emulator): ``sens`` = (position step, pressure step, delay in
samples); the steps quantise (0: exact) after the additive ``noise`` of the
sample (columns x, p1, p2).  With steps 0, delay 0 and zero noise the
controller sees the plant's outputs exactly.
"""

from .controller import N_CSTATE, S_FD, S_VHAT, control
from .jit import kernel, np, parallel_kernel, prange
from .plant import P1, P2, V, X, advance, fluid_force, sensor_pressures
from .trajectory import evaluate

#: Columns of a closed-loop record.
COLUMNS = ("time", "u", "x", "p1", "p2", "x_true", "v", "p1_true", "p2_true", "F",
           "x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot", "u_ref", "v_est", "F_d")
N_COLUMNS = len(COLUMNS)


@kernel
def quantise(value, step):
    """Round to the converter's step (0: no quantisation)."""
    if step <= 0.0:
        return value
    return np.round(value / step) * step


@kernel
def simulate_into(rec, P, Pc, Pt, y, mode, Ts, n_sub, sens, noise):
    """Run len(rec) samples from state (y, mode), writing the record rows."""
    n = y.shape[0]
    w = np.zeros((6, n))
    ynew = np.zeros(n)
    cs = np.zeros(N_CSTATE)
    ref = np.zeros(7)
    T = rec.shape[0]
    delay = int(sens[2])
    hist = np.zeros((delay + 1, 3))
    for k in range(T):
        t = k * Ts
        evaluate(t, Pt, ref)
        pm1, pm2 = sensor_pressures(y, P)
        slot = k % (delay + 1)
        hist[slot, 0] = quantise(y[X] + noise[k, 0], sens[0])
        hist[slot, 1] = quantise(pm1 + noise[k, 1], sens[1])
        hist[slot, 2] = quantise(pm2 + noise[k, 2], sens[1])
        old = (k - delay) % (delay + 1) if k >= delay else 0
        xm = hist[old, 0]
        p1m = hist[old, 1]
        p2m = hist[old, 2]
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
        r[9] = fluid_force(y, P)
        for i in range(7):
            r[10 + i] = ref[i]
        r[17] = cs[S_VHAT]
        r[18] = cs[S_FD]
        mode = advance(y, mode, u, P, Ts, n_sub, w, ynew)
    return mode


def simulate(P, Pc, Pt, y0, mode0, n_samples, Ts, n_sub, sens=None, noise=None):
    """One closed-loop run: a record array (n_samples, len(COLUMNS))."""
    rec = np.empty((n_samples, N_COLUMNS))
    y = np.array(y0, dtype=float)
    sens = np.zeros(3) if sens is None else np.asarray(sens, dtype=float)
    noise = np.zeros((n_samples, 3)) if noise is None else np.asarray(noise, dtype=float)
    simulate_into(rec, np.asarray(P, float), np.asarray(Pc, float), np.asarray(Pt, float),
                  y, int(mode0), float(Ts), int(n_sub), sens, noise)
    return rec


@parallel_kernel
def _simulate_batch(rec, P, Pc, Pt, y0, mode0, Ts, n_sub, sens, noise):
    for k in prange(rec.shape[0]):
        y = y0[k].copy()
        simulate_into(rec[k], P[k], Pc[k], Pt[k], y, mode0[k], Ts, n_sub, sens[k], noise[k])


def simulate_batch(P, Pc, Pt, y0, mode0, n_samples, Ts, n_sub, sens=None, noise=None):
    """Many closed-loop runs at once (one per row of P, Pc, Pt, y0, mode0),
    run in parallel over the cores: records (K, n_samples, len(COLUMNS))."""
    P = np.atleast_2d(np.asarray(P, float))
    K = P.shape[0]
    Pc = np.broadcast_to(np.asarray(Pc, float), (K, np.shape(Pc)[-1])).copy()
    Pt = np.broadcast_to(np.asarray(Pt, float), (K, np.shape(Pt)[-1])).copy()
    y0 = np.broadcast_to(np.asarray(y0, float), (K, np.shape(y0)[-1])).copy()
    mode0 = np.broadcast_to(np.asarray(mode0, np.int64), (K,)).copy()
    sens = np.zeros((K, 3)) if sens is None else np.broadcast_to(np.asarray(sens, float), (K, 3)).copy()
    noise = (np.zeros((K, n_samples, 3)) if noise is None
             else np.broadcast_to(np.asarray(noise, float), (K, n_samples, 3)).copy())
    rec = np.empty((K, n_samples, N_COLUMNS))
    _simulate_batch(rec, P, Pc, Pt, y0, mode0, float(Ts), int(n_sub), sens, noise)
    return rec
