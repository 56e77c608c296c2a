"""Reference trajectories of the paper's experiments, with exact derivatives.

Kinds (``Pt[KIND]``):

- ``SINE``: x_ref = x0 + amp*sin(2*pi*freq*t)           (sections VIII.B)
- ``STEPS``: x_ref = x0 + sum_i d_i * s((t - t_i)/T_i), the smooth step
  s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 of a 7th-order
  polynomial (zero velocity, acceleration and jerk at both ends; peak speed
  2.1875*d/T).  A sequence of overlapping moves is the long path (VIII.D).
- ``FORCE_SINE``: F_ref = f0 + famp*sin(2*pi*ffreq*t), x_ref = x0 (VII).

Any kind may add a valve-command signal u_ref for open-loop and
identification runs (section V.A): u_ref = u_off + u_amp*sin(phi(t)), a
linear chirp from u_f0 to u_f1 Hz over u_T seconds (then held at u_f1), plus
a pseudo-random binary signal +-u_prbs switching every u_prbs_dt seconds
(a hash of the interval index, so any tool gets the same sequence).  The
P law adds u_ref to its output; with kP = 0 that is a pure open-loop test.

Outputs: x_ref, v_ref, a_ref, j_ref (m, m/s, m/s^2, m/s^3), F_ref, F_ref_dot
(N, N/s), u_ref (1).  The parameter vector ``Pt`` has the slots named below;
moves are stored from slot ``MOVES`` on as triples (t_i, d_i, T_i).
"""
import math

from .jit import kernel, np

SINE, STEPS, FORCE_SINE = 0, 1, 2
(KIND, X0, AMP, FREQ, F0, FAMP, FFREQ, N_MOVES, U_OFF, U_AMP, U_F0, U_F1, U_T,
 U_PRBS, U_PRBS_DT) = range(15)
MOVES = 15
#: Names of the trajectory outputs, in order.
OUTPUTS = ("x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot", "u_ref")
N_OUT = len(OUTPUTS)
MAX_MOVES = 16
N_TRAJ = MOVES + 3 * MAX_MOVES


@kernel
def smooth_step(tau):
    """(s, s', s'', s''') of the 7th-order smooth step at tau (clamped to [0, 1])."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    t4 = t3 * tau
    s = t4 * (35.0 - 84.0 * tau + 70.0 * t2 - 20.0 * t3)
    ds = t3 * (140.0 - 420.0 * tau + 420.0 * t2 - 140.0 * t3)
    dds = t2 * (420.0 - 1680.0 * tau + 2100.0 * t2 - 840.0 * t3)
    ddds = tau * (840.0 - 5040.0 * tau + 8400.0 * t2 - 4200.0 * t3)
    return s, ds, dds, ddds


@kernel
def prbs(index):
    """+1 or -1 for an interval index: bit 0 of an integer hash (splitmix-like, 32 bit)."""
    h = (index * 2654435761 + 40503) & 0xFFFFFFFF
    h = ((h ^ (h >> 16)) * 0x45D9F3B) & 0xFFFFFFFF
    h = ((h ^ (h >> 16)) * 0x45D9F3B) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return 1.0 if (h & 1) == 1 else -1.0


@kernel
def evaluate(t, Pt, out):
    """Write (x_ref, v_ref, a_ref, j_ref, F_ref, F_ref_dot, u_ref) at time t into out."""
    kind = int(Pt[KIND])
    x = Pt[X0]
    v = 0.0
    a = 0.0
    j = 0.0
    F = 0.0
    dF = 0.0
    if kind == SINE:
        w = 2.0 * math.pi * Pt[FREQ]
        A = Pt[AMP]
        s = math.sin(w * t)
        c = math.cos(w * t)
        x += A * s
        v = A * w * c
        a = -A * w * w * s
        j = -A * w * w * w * c
    elif kind == STEPS:
        for i in range(int(Pt[N_MOVES])):
            t0 = Pt[MOVES + 3 * i]
            d = Pt[MOVES + 3 * i + 1]
            T = Pt[MOVES + 3 * i + 2]
            s, ds, dds, ddds = smooth_step((t - t0) / T)
            x += d * s
            v += d * ds / T
            a += d * dds / (T * T)
            j += d * ddds / (T * T * T)
    else:
        w = 2.0 * math.pi * Pt[FFREQ]
        F = Pt[F0] + Pt[FAMP] * math.sin(w * t)
        dF = Pt[FAMP] * w * math.cos(w * t)
    out[0] = x
    out[1] = v
    out[2] = a
    out[3] = j
    out[4] = F
    out[5] = dF
    uref = Pt[U_OFF]
    if Pt[U_AMP] != 0.0:
        f0 = Pt[U_F0]
        f1 = Pt[U_F1]
        T = Pt[U_T]
        if T > 0.0 and t < T:
            phase = f0 * t + 0.5 * (f1 - f0) / T * t * t
        else:
            phase = f0 * T + 0.5 * (f1 - f0) * T + f1 * (t - T) if T > 0.0 else f0 * t
        uref += Pt[U_AMP] * math.sin(2.0 * math.pi * phase)
    if Pt[U_PRBS] != 0.0 and Pt[U_PRBS_DT] > 0.0:
        uref += Pt[U_PRBS] * prbs(int(math.floor(t / Pt[U_PRBS_DT] + 1e-9)))
    out[6] = uref


def sine(x0, amp, freq):
    """Pt of a position sine."""
    Pt = np.zeros(N_TRAJ)
    Pt[KIND], Pt[X0], Pt[AMP], Pt[FREQ] = SINE, x0, amp, freq
    return Pt


def force_sine(x0, f0, famp, ffreq):
    """Pt of a force sine (the piston held at x0 by friction)."""
    Pt = np.zeros(N_TRAJ)
    Pt[KIND], Pt[X0], Pt[F0], Pt[FAMP], Pt[FFREQ] = FORCE_SINE, x0, f0, famp, ffreq
    return Pt


def moves(x0, move_list):
    """Pt of a sequence of smooth moves [(t_start, distance, rise_time), ...]."""
    if len(move_list) > MAX_MOVES:
        raise ValueError(f"at most {MAX_MOVES} moves, got {len(move_list)}")
    Pt = np.zeros(N_TRAJ)
    Pt[KIND], Pt[X0], Pt[N_MOVES] = STEPS, x0, len(move_list)
    for i, (t0, d, T) in enumerate(move_list):
        if T <= 0:
            raise ValueError(f"move {i}: rise time {T!r} s must be > 0")
        Pt[MOVES + 3 * i:MOVES + 3 * i + 3] = (t0, d, T)
    return Pt


def with_command(Pt, u_off=0.0, u_amp=0.0, f0=0.0, f1=0.0, T=0.0, prbs_amp=0.0, prbs_dt=0.0):
    """Pt with a valve-command chirp and PRBS u_ref added (see module docstring)."""
    Pt = np.array(Pt, dtype=float)
    Pt[U_OFF], Pt[U_AMP], Pt[U_F0], Pt[U_F1], Pt[U_T] = u_off, u_amp, f0, f1, T
    Pt[U_PRBS], Pt[U_PRBS_DT] = prbs_amp, prbs_dt
    return Pt


def hold(x0):
    """Pt of a constant position reference (use with with_command)."""
    Pt = np.zeros(N_TRAJ)
    Pt[KIND], Pt[X0] = STEPS, x0
    return Pt


def sample(Pt, times):
    """Trajectory outputs at many times: array (len(times), N_OUT)."""
    out = np.empty((len(times), N_OUT))
    for i, t in enumerate(times):
        evaluate(float(t), Pt, out[i])
    return out
