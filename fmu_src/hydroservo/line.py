"""Hydraulic lines between valve and cylinder ports (rig emulator effect).

Each line is a lumped ladder of N = LINE_SEGMENTS segments: node pressures
p_j with volume V_line/N each, and segment flows q_j through an inertance L
and a laminar resistance R, the last one discharging into the chamber:

    p_0'   = beta_e/Vn * (q_valve - q_0)
    p_j'   = beta_e/Vn * (q_{j-1} - q_j)
    q_j'   = (p_j - p_{j+1} - R*q_j)/L,   p_N = chamber pressure.

The valve sees p_0; the pressure transducers sit at the cylinder ports
(the chamber pressures).  The lines hold ``line_frac`` of V10/V20, so at low frequency the
total volume is the nominal one.  L is set so that the first standing-wave
mode at mid-stroke lies at ``line_f`` (about c/(4*length) for a line feeding
a large chamber; it rises towards the cap end as the chamber shrinks), and
R = 2*zeta*omega*L gives the mode its damping ratio.
"""
import math

from .chamber import bulk_modulus
from .errors import ParameterError
from .jit import HAVE_NUMPY, kernel, np
from .parameters import (
    A1,
    A2,
    BETA,
    LINE_F,
    LINE_FRAC,
    LINE_L1,
    LINE_L2,
    LINE_R1,
    LINE_R2,
    LINE_SEGMENTS,
    LINE_ZETA,
    STROKE,
    V10,
    V20,
)


def ladder_modes(v_line, v_chamber, beta, inertance, n=LINE_SEGMENTS):
    """Undamped mode frequencies (Hz) of a line ladder feeding a chamber.

    The valve end is a flow source (closed end); the chamber is the last
    capacitance.  Linear analysis of the equations in the module docstring.
    """
    if not HAVE_NUMPY:
        raise ParameterError("line dynamics (line_f > 0) need numpy (the line modes are "
                             "eigenvalues), which this Python does not have; set line_f = 0")
    cap = np.full(n + 1, v_line / n / beta)
    cap[n] = v_chamber / beta
    # incidence: segment j flows from node j to node j+1
    B = np.zeros((n + 1, n))
    for j in range(n):
        B[j, j] = -1.0
        B[j + 1, j] = 1.0
    # p' = C^-1 B q ; q' = -B^T p / L  ->  p'' = -C^-1 B B^T p / L
    K = (B @ B.T) / cap[:, None] / inertance
    w2 = np.sort(np.linalg.eigvals(K).real)
    w2 = w2[w2 > 1e-9 * w2.max()]
    return np.sqrt(w2) / (2.0 * math.pi)


def derive_line_parameters(P):
    """Fill the derived line slots (inertance, resistance per segment) of P.

    Returns the fastest line mode frequency (Hz) at the cap-end stop (for the
    choice of the integrator sub-step), or 0 without line dynamics.
    """
    f = P[LINE_F]
    if f <= 0.0:
        P[LINE_L1] = P[LINE_R1] = P[LINE_L2] = P[LINE_R2] = 0.0
        return 0.0
    frac = P[LINE_FRAC]
    beta = P[BETA]
    x_mid = 0.5 * P[STROKE]
    fmax = 0.0
    for v0, _area, vol_ch, iL, iR in (
            (P[V10], P[A1], P[V10] * (1 - frac) + P[A1] * x_mid, LINE_L1, LINE_R1),
            (P[V20], P[A2], P[V20] * (1 - frac) + P[A2] * x_mid, LINE_L2, LINE_R2)):
        f_unit = ladder_modes(v0 * frac, vol_ch, beta, 1.0)[0]
        L = (f_unit / f) ** 2
        P[iL] = L
        P[iR] = 2.0 * P[LINE_ZETA] * (2.0 * math.pi * f) * L
        f_end = ladder_modes(v0 * frac, v0 * (1 - frac), beta, L)
        fmax = max(fmax, f_end[-1])
    return fmax


@kernel
def line_rates(y, base, q_valve, p_chamber, side, P, dy):
    """Write the line's state derivatives into dy; return the flow into the chamber.

    ``base`` is the index of the line's first node pressure in the state;
    its N node pressures are followed by its N segment flows.
    """
    n = LINE_SEGMENTS
    if side == 0:
        vn = P[V10] * P[LINE_FRAC] / n
        L = P[LINE_L1]
        R = P[LINE_R1]
    else:
        vn = P[V20] * P[LINE_FRAC] / n
        L = P[LINE_L2]
        R = P[LINE_R2]
    q_prev = q_valve
    for j in range(n):
        pj = y[base + j]
        qj = y[base + n + j]
        p_next = p_chamber if j == n - 1 else y[base + j + 1]
        dy[base + j] = bulk_modulus(pj, P) / vn * (q_prev - qj)
        dy[base + n + j] = (pj - p_next - R * qj) / L
        q_prev = qj
    return q_prev
