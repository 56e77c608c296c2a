"""LuGre (pre-sliding) friction in the core: the bristle law, its limits and the plant with it.

Expected values come from the LuGre equations (Canudas de Wit et al. 1995)
and from the Karnopp model the LuGre model reduces to in steady sliding,
never from a previous run.
"""
import math

import numpy as np
import pytest
from hydroservo import parameters as prm
from hydroservo.friction import lugre_rates, mode_at_rest, presliding_state, slip_force, sticks
from hydroservo.plant import Plant, state_size, substeps

from bench.diagnosis import replay
from bench.emulator import EFFECTS, RigEmulator, apply_effects


def lugre(P, sigma0=5e6, zeta_b=0.6, ratio=(1.6, 1.3), v_s=0.01):
    P = P.copy()
    P[prm.FS_POS], P[prm.FS_NEG] = ratio[0] * P[prm.FC_POS], ratio[1] * P[prm.FC_NEG]
    P[prm.V_STRIBECK] = v_s
    P[prm.LUGRE_SIGMA0] = sigma0
    P[prm.LUGRE_SIGMA1] = zeta_b * 2.0 * math.sqrt(sigma0 * P[prm.MASS])
    return P


@pytest.mark.parametrize("v", [0.002, 0.01, 0.05, -0.003, -0.2])
def test_steady_sliding_gives_the_stribeck_curve(P, v):
    """At z = sign(v) g(v)/sigma0 the bristles do not move and F_f = g(v): eq. (17) with Stribeck."""
    Pl = lugre(P)
    d = 1 if v > 0 else -1
    fc, fs = (Pl[prm.FC_POS], Pl[prm.FS_POS]) if d > 0 else (Pl[prm.FC_NEG], Pl[prm.FS_NEG])
    g = fc + (fs - fc) * math.exp(-(v / Pl[prm.V_STRIBECK]) ** 2)
    z = presliding_state(Pl, v, 0.0)
    assert z == pytest.approx(d * g / Pl[prm.LUGRE_SIGMA0], rel=1e-12)
    F, dz = lugre_rates(v, z, Pl)
    assert dz == pytest.approx(0.0, abs=1e-12 * abs(v))
    assert F == pytest.approx(d * g, rel=1e-12)
    # the same force as the Karnopp model sliding at v
    Pk = Pl.copy()
    Pk[prm.LUGRE_SIGMA0] = Pk[prm.LUGRE_SIGMA1] = 0.0
    assert F == pytest.approx(slip_force(v, d, Pk), rel=1e-12)


def test_presliding_is_a_spring_then_saturates(P):
    """From z = 0 at constant small v the friction grows like sigma0 * displacement, then
    levels off at g(v): dz/dt = v (1 - sigma0 |z| / g) integrates to z = g/sigma0 (1 - exp(-sigma0 x / g))."""
    Pl = lugre(P, zeta_b=0.0)
    v = 1e-3
    s0 = Pl[prm.LUGRE_SIGMA0]
    g = Pl[prm.FC_POS] + (Pl[prm.FS_POS] - Pl[prm.FC_POS]) * math.exp(-(v / Pl[prm.V_STRIBECK]) ** 2)
    z, h = 0.0, 1e-6
    for step in range(1, 301):
        # RK4 on dz/dt at constant v
        k1 = lugre_rates(v, z, Pl)[1]
        k2 = lugre_rates(v, z + 0.5 * h * k1, Pl)[1]
        k3 = lugre_rates(v, z + 0.5 * h * k2, Pl)[1]
        k4 = lugre_rates(v, z + h * k3, Pl)[1]
        z += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x = v * step * h
        assert z == pytest.approx(g / s0 * (1.0 - math.exp(-s0 * x / g)), rel=1e-6)
    F_small = lugre_rates(v, 1e-7, Pl)[0]
    assert F_small == pytest.approx(s0 * 1e-7 + 0.0, rel=1e-12)   # zeta_b = 0: the spring alone


def test_state_size_substeps_and_no_sticking(P):
    Pl = lugre(P)
    assert state_size(Pl) == state_size(P) + 1 == 5
    Pv = Pl.copy()
    Pv[prm.SPOOL_FN] = 100.0
    assert state_size(Pv) == 7
    assert not sticks(Pl) and sticks(P)
    # inside the stroke a LuGre piston at rest is never "stuck": the mode gives the force's direction
    assert mode_at_rest(100.0, 0.6, Pl) == 1 and mode_at_rest(-100.0, 0.6, Pl) == -1
    # a stiff bristle needs a finer sub-step: RK4 stability of sigma0 |v| / g
    Ps = lugre(P, sigma0=1e8)
    assert substeps(Ps, 0.002) > substeps(Pl, 0.002) >= substeps(P, 0.002)


def test_stiff_bristles_approach_karnopp_sliding(P, Ts):
    """A steady move under a held command (fast enough to be past the Stribeck dip, where stick-slip
    cycles would start): LuGre and Karnopp reach the same velocity (same steady friction), and the
    LuGre position lags by about the pre-sliding displacement only."""
    Pl = lugre(P, sigma0=1e7)
    Pk = Pl.copy()
    Pk[prm.LUGRE_SIGMA0] = Pk[prm.LUGRE_SIGMA1] = 0.0
    out = []
    for Pp in (Pk, Pl):
        pl = Plant(Pp, Ts)
        for _ in range(500):
            pl.step(0.2)
        out.append(pl.outputs())
    (xk, vk, *_), (xl, vl, *_) = out
    assert vl == pytest.approx(vk, rel=0.01)
    assert abs(xl - xk) < 5 * max(Pl[prm.FS_POS], Pl[prm.FC_POS]) / Pl[prm.LUGRE_SIGMA0] + 1e-4


def test_lugre_rig_runs_and_keeps_energy_bounded(rig):
    """The emulator switches LuGre on from [effects.stiction] sigma0 and runs a closed loop."""
    eff = {"stiction": {**EFFECTS["stiction"].defaults(), "sigma0": 4e6, "zeta_b": 0.5}}
    P, _ = apply_effects(rig.plant_vector(), eff)
    assert P[prm.LUGRE_SIGMA0] == 4e6
    assert P[prm.LUGRE_SIGMA1] == pytest.approx(0.5 * 2 * math.sqrt(4e6 * P[prm.MASS]))
    emu = RigEmulator(rig, eff)
    from bench.experiment.scenarios import get_scenario
    rec = emu.run(get_scenario("position_sine_2hz"), duration=1.0)
    assert np.isfinite(rec).all()
    x = rec[:, 2]
    assert np.ptp(x) > 1e-3 and np.ptp(x) < 0.1


def test_start_deflection_direction_is_projected_out(P):
    """project_extra leaves residuals orthogonal to the extra direction, window by window."""
    rng = np.random.default_rng(3)
    r = rng.normal(size=(2, 4, 30, 3))
    d = rng.normal(size=(2, 4, 30, 3))
    out = replay.project_extra(r, d)
    dots = np.einsum("skwc,skwc->sk", out, d)
    np.testing.assert_allclose(dots, 0.0, atol=1e-10)
    # a residual already orthogonal is untouched
    np.testing.assert_allclose(replay.project_extra(out, d), out, atol=1e-12)
