"""Slots of the independent emulator's vectors: plant parameters ``P``, state ``y``, acquisition ``S``.

Plain integer constants, so the compiled kernels index flat float arrays.
Every effect is off at its slot's value 0 (the nominal plant of the paper,
eqs. 1-6 and 17, with Coulomb friction and sticking).
"""

# --- plant parameters P ----------------------------------------------------------------
_P_NAMES = (
    # nominal plant (eqs. 1-6, 17)
    "stroke", "A1", "A2", "V10", "V20", "mass", "ps", "pr", "beta",
    "c1", "c2", "c3", "c4", "u_max", "fc_pos", "fc_neg", "viscous", "dp_t", "p_floor",
    "stop_k", "stop_c",
    # entrained air: law 0 off, 1 Merritt linear mixture, 2 polytropic free gas,
    # 3 polytropic free gas dissolving linearly up to air_pc
    "air_law", "air_x", "air_n", "air_pc", "p_atm",
    # friction: model 0 hybrid stick-slip with a Stribeck curve, 1 generalised Maxwell-slip
    "fr_model", "fs_pos", "fs_neg", "vs_pos", "vs_neg", "delta_pos", "delta_neg",
    "gms_k", "gms_tau", "gms_zeta",
    # position-dependent friction (outside every class): kind 0 off, 1 bump, 2 ripple
    "patch_kind", "patch_f", "patch_x", "patch_w",
    # supply: model 0 ideal, 1 feed resistance + accumulator, 2 compensated pump + relief
    "sup_model", "sup_r_lam", "sup_r_turb", "sup_cap", "sup_tau", "sup_gain", "sup_qmax",
    "sup_relief", "sup_k_relief",
    # spool: order 0 ideal, 1, 2; rate limit 0 = none; dead time s
    "spool_order", "spool_tau", "spool_wn", "spool_zeta", "spool_rate", "spool_dead",
    # transmission lines valve -> ports: on 0/1, delay T s, impedances, loss filter time constant
    "line_on", "line_T", "line_zc1", "line_zc2", "line_tauf", "line_v1", "line_v2",
    # internal leakage: laminar + turbulent part + a position-dependent worn band
    "leak_cl", "leak_ct", "leak_band", "leak_x", "leak_w",
    # valve overlap: kind 0 off, 1 sharp overlap with null leakage, 2 gain rising over a band, 3 tanh
    "ovl_kind", "ovl_u", "ovl_cn",
    # valve null bias (outside every class)
    "u_bias",
    # external load (outside every class): kind 0 off, 1 spring-mass, 2 sinusoidal force
    "ext_kind", "ext_m", "ext_k", "ext_c", "ext_f", "ext_freq", "ext_phase",
)
(STROKE, A1, A2, V10, V20, MASS, PS, PR, BETA, C1, C2, C3, C4, U_MAX, FC_POS, FC_NEG, VISCOUS,
 DP_T, P_FLOOR, STOP_K, STOP_C, AIR_LAW, AIR_X, AIR_N, AIR_PC, P_ATM, FR_MODEL, FS_POS, FS_NEG,
 VS_POS, VS_NEG, DELTA_POS, DELTA_NEG, GMS_K, GMS_TAU, GMS_ZETA, PATCH_KIND, PATCH_F, PATCH_X,
 PATCH_W, SUP_MODEL, SUP_R_LAM, SUP_R_TURB, SUP_CAP, SUP_TAU, SUP_GAIN, SUP_QMAX, SUP_RELIEF,
 SUP_K_RELIEF, SPOOL_ORDER, SPOOL_TAU, SPOOL_WN, SPOOL_ZETA, SPOOL_RATE, SPOOL_DEAD, LINE_ON,
 LINE_T, LINE_ZC1, LINE_ZC2, LINE_TAUF, LINE_V1, LINE_V2, LEAK_CL, LEAK_CT, LEAK_BAND, LEAK_X,
 LEAK_W, OVL_KIND, OVL_U, OVL_CN, U_BIAS, EXT_KIND, EXT_M, EXT_K, EXT_C, EXT_F, EXT_FREQ,
 EXT_PHASE) = range(78)
N_P = len(_P_NAMES)
assert N_P == 78
P_NAMES = _P_NAMES

# --- plant state y ---------------------------------------------------------------------
(X, V, P1, P2, US, VS, PSN, QP, CA1, CB1, CA2, CB2, X2, V2) = range(14)
#: GMS element forces follow from slot F_GMS on
F_GMS = 14
N_GMS = 4
N_Y = F_GMS + N_GMS

# --- acquisition settings S ------------------------------------------------------------
_S_NAMES = (
    "delay",          # transport delay of every channel, samples (fractional)
    "aa_on", "aa_wn", "aa_zeta",   # anti-alias low-pass (2nd order) before the converter
    "snub_tau",       # pressure snubber lag, s (outside every class)
    "backlash",       # play between rod and position transducer, m (outside)
    "xnl_amp", "xnl_len", "xnl_phase",   # position transducer nonlinearity (outside)
    "gx", "g1", "g2",  # channel gains
    "ox", "o1", "o2",  # channel offsets
    "x_lo", "x_hi", "p_lo", "p_hi",  # output ranges (clipping)
    "qx", "qp",        # converter steps (0: none)
    "tap",             # pressure taps: 0 at the cylinder ports, 1 in the valve manifold
)
(S_DELAY, S_AA_ON, S_AA_WN, S_AA_ZETA, S_SNUB_TAU, S_BACKLASH, S_XNL_AMP, S_XNL_LEN, S_XNL_PHASE,
 S_GX, S_G1, S_G2, S_OX, S_O1, S_O2, S_X_LO, S_X_HI, S_P_LO, S_P_HI, S_QX, S_QP, S_TAP) = range(22)
N_S = len(_S_NAMES)
assert N_S == 22
S_NAMES = _S_NAMES


def p_index(name):
    """Slot of a plant parameter by name."""
    return _P_NAMES.index(name)


def s_index(name):
    """Slot of an acquisition setting by name."""
    return _S_NAMES.index(name)
