"""Reference trajectories: exact derivatives against finite differences, the
smooth step's boundary values and peak speed, the command chirp's phase."""
import math

import numpy as np
import pytest
from hydroservo import trajectory
from hydroservo.trajectory import OUTPUTS, evaluate, smooth_step
from scipy.integrate import quad

X, V, A, J, F, DF, U = range(7)
assert OUTPUTS == ("x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot", "u_ref")


def at(Pt, t):
    out = np.empty(7)
    evaluate(float(t), Pt, out)
    return out


def central_difference(Pt, t, h):
    return (at(Pt, t + h) - at(Pt, t - h)) / (2 * h)


def assert_chain(Pt, times, h, rel, pairs=((X, V), (V, A), (A, J))):
    """Each output's central difference matches the next output."""
    for t in times:
        d = central_difference(Pt, t, h)
        exact = at(Pt, t)
        for f, df in pairs:
            scale = max(np.abs([at(Pt, s)[df] for s in np.linspace(0, times[-1], 50)]).max(), 1e-12)
            assert d[f] == pytest.approx(exact[df], abs=rel * scale), (OUTPUTS[f], t)


TIMES = np.linspace(0.0137, 1.9, 41)


@pytest.mark.parametrize("freq", [2.0, 8.5, 11.5])
def test_sine_derivatives(freq):
    Pt = trajectory.sine(0.61, 0.0051, freq)
    assert_chain(Pt, TIMES, 1e-5, 1e-6)
    out = at(Pt, 0.3)
    assert out[X] == pytest.approx(0.61 + 0.0051 * math.sin(2 * math.pi * freq * 0.3), rel=1e-15)
    assert out[F] == 0.0 and out[DF] == 0.0 and out[U] == 0.0


def test_moves_derivatives_overlapping():
    """Three moves, two of them overlapping (the long path)."""
    Pt = trajectory.moves(0.2, [(0.1, 0.3, 0.8), (0.5, -0.1, 0.4), (1.2, 0.05, 0.11)])
    assert_chain(Pt, TIMES, 1e-5, 1e-6)


def test_force_sine_derivative():
    Pt = trajectory.force_sine(0.61, 200.0, 1500.0, 30.0)
    assert_chain(Pt, TIMES, 1e-6, 1e-6, pairs=((F, DF),))
    out = at(Pt, 0.01)
    assert out[F] == pytest.approx(200.0 + 1500.0 * math.sin(2 * math.pi * 30.0 * 0.01), rel=1e-14)
    assert tuple(out[:4]) == (0.61, 0.0, 0.0, 0.0)


def test_command_chirp_phase_and_derivative():
    """u_ref = u_off + u_amp sin(2 pi phi), phi' = the instantaneous frequency,
    linear from f0 to f1 over T and held at f1 after: phi is integrated
    numerically here, and du/dt checked by finite differences."""
    u_off, u_amp, f0, f1, T = 0.05, 0.2, 1.0, 30.0, 2.0
    Pt = trajectory.with_command(trajectory.hold(0.5), u_off=u_off, u_amp=u_amp, f0=f0, f1=f1, T=T)
    f_inst = lambda t: f0 + (f1 - f0) * t / T if t < T else f1
    for t in np.concatenate([np.linspace(0.0, 3.0, 61), [T - 1e-9, T + 1e-9]]):
        phi = quad(f_inst, 0.0, min(t, T), epsabs=1e-13)[0] + f1 * max(t - T, 0.0)
        assert at(Pt, t)[U] == pytest.approx(u_off + u_amp * math.sin(2 * math.pi * phi), abs=1e-9)
        if 1e-3 < t and abs(t - T) > 1e-3:
            h = 1e-6
            du = (at(Pt, t + h)[U] - at(Pt, t - h)[U]) / (2 * h)
            assert du == pytest.approx(u_amp * 2 * math.pi * f_inst(t) * math.cos(2 * math.pi * phi),
                                       abs=1e-6 * u_amp * 2 * math.pi * f1)
    assert at(Pt, 0.7)[X] == 0.5 and at(Pt, 0.7)[V] == 0.0


def test_smooth_step_boundaries():
    assert smooth_step(0.0) == (0.0, 0.0, 0.0, 0.0)
    assert smooth_step(1.0) == (1.0, 0.0, 0.0, 0.0)
    assert smooth_step(-0.3) == (0.0, 0.0, 0.0, 0.0)
    assert smooth_step(1.7) == (1.0, 0.0, 0.0, 0.0)
    # the polynomial itself reaches the boundary values smoothly
    for tau in (1e-9, 1 - 1e-9):
        s = smooth_step(tau)
        assert s[0] == pytest.approx(round(tau), abs=1e-12)
        assert abs(s[1]) < 1e-12 and abs(s[2]) < 1e-12 and abs(s[3]) < 1e-6
    for tau in np.linspace(0, 1, 11):
        assert smooth_step(tau)[0] + smooth_step(1 - tau)[0] == pytest.approx(1.0, abs=1e-14)
    s = np.array([smooth_step(tau)[0] for tau in np.linspace(0, 1, 1001)])
    assert np.all(np.diff(s) >= 0.0)


def test_move_endpoints():
    x0, t0, d, T = 0.4, 0.25, 0.05, 0.11
    Pt = trajectory.moves(x0, [(t0, d, T)])
    np.testing.assert_array_equal(at(Pt, t0)[:4], [x0, 0.0, 0.0, 0.0])
    end = at(Pt, t0 + T)[:4]           # tau rounds to 1 - 1e-16 or so
    scale = np.array([1.0, 1 / T, 1 / T ** 2, 1 / T ** 3]) * d * 1e-10
    assert np.all(np.abs(end - [x0 + d, 0.0, 0.0, 0.0]) <= scale), end
    np.testing.assert_array_equal(at(Pt, 0.0)[:4], [x0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(at(Pt, 5.0)[:4], [x0 + d, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("d, T", [(0.05, 0.15), (0.05, 0.11), (-1.0, 8.0)])
def test_peak_speed(d, T):
    """Peak speed 2.1875*d/T (s'(1/2) = 35/16), at the middle of the move."""
    Pt = trajectory.moves(0.6, [(0.2, d, T)])
    grid = 0.2 + np.linspace(0, T, 4001)
    v = np.array([at(Pt, t)[V] for t in grid])
    k = np.argmax(np.abs(v))
    assert abs(v[k]) == pytest.approx(2.1875 * abs(d) / T, rel=1e-12)
    assert grid[k] == pytest.approx(0.2 + T / 2, abs=1e-12)


def test_sample_and_builders():
    Pt = trajectory.moves(0.3, [(0.0, 0.1, 0.5)])
    times = np.linspace(0, 1, 7)
    np.testing.assert_array_equal(trajectory.sample(Pt, times), np.array([at(Pt, t) for t in times]))
    with pytest.raises(ValueError):
        trajectory.moves(0.3, [(0.0, 0.1, 0.0)])
    with pytest.raises(ValueError):
        trajectory.moves(0.3, [(0.1 * i, 0.01, 0.1) for i in range(trajectory.MAX_MOVES + 1)])
    assert np.all(trajectory.sample(trajectory.hold(0.7), times)[:, 0] == 0.7)
