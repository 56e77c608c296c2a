"""Property-based fuzzing of the plant (hypothesis): random command sequences,
parameters and initial states inside the documented ranges.

Invariants: no NaN, x inside [0, stroke], pressures >= p_floor, and the
mechanical mode consistent with the velocity (stuck: v = 0; sliding: v has
the mode's sign or is 0 at a reversal).
"""
import math

import numpy as np
from hydroservo.parameters import (
    BETA,
    C1,
    C2,
    C3,
    C4,
    DP_LAM,
    FC_NEG,
    FC_POS,
    FS_NEG,
    FS_POS,
    MASS,
    P_FLOOR,
    PS,
    STROKE,
    U_MAX,
    V10,
    V20,
    VISCOUS,
)
from hydroservo.plant import Plant, check_plant_parameters
from hydroservo.rig import nominal_rig
from hydroservo.valve import flows, signed_root
from hypothesis import given, settings
from hypothesis import strategies as st

NOMINAL = nominal_rig()
SCALED = (BETA, C1, C2, C3, C4, MASS, FC_POS, FC_NEG, PS, V10, V20)

scale = st.floats(0.5, 2.0)
fraction = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))


@st.composite
def plants(draw):
    P = NOMINAL.plant_vector()
    for i in SCALED:
        P[i] *= draw(scale)
    P[FS_POS] = P[FC_POS] * draw(st.floats(1.0, 2.0))     # breakaway >= Coulomb
    P[FS_NEG] = P[FC_NEG] * draw(st.floats(1.0, 2.0))
    P[VISCOUS] = draw(st.floats(0.0, 2000.0))
    P[U_MAX] = draw(st.floats(0.5, 1.0))
    P[DP_LAM] = draw(st.floats(1.0e4, 2.0e5))
    P[P_FLOOR] = draw(st.floats(-1.0e5, 0.0))
    check_plant_parameters(P)                            # inside the documented ranges
    return P


@settings(max_examples=60, deadline=None)
@given(P=plants(),
       commands=st.lists(st.floats(-1.5, 1.5), min_size=1, max_size=30),
       hold=st.integers(1, 25),
       x0=fraction, v0=st.floats(-0.4, 0.4), p1=fraction, p2=fraction)
def test_plant_stays_physical(P, commands, hold, x0, v0, p1, p2):
    s, pf = P[STROKE], P[P_FLOOR]
    x0 = x0 * s          # may start at a stop, even moving into it
    plant = Plant(P, NOMINAL.Ts, x0=x0, v0=v0, p1_0=p1 * P[PS], p2_0=p2 * P[PS])
    for u in commands:
        for _ in range(hold):
            y = plant.step(u)
            x, v, pa, pb = y[:4]
            mode = plant.mode
            assert all(math.isfinite(c) for c in (x, v, pa, pb))
            assert 0.0 <= x <= s
            assert pa >= pf and pb >= pf
            assert mode in (-1, 0, 1)
            if mode == 0:
                assert v == 0.0
            else:
                assert mode * v >= 0.0


@settings(max_examples=200, deadline=None)
@given(dp=st.floats(-1e7, 1e7), dp_lam=st.floats(1.0, 1e6), frac=st.floats(1e-6, 1.0))
def test_signed_root_is_odd_monotone_and_bounded(dp, dp_lam, frac):
    r = signed_root(dp, dp_lam)
    assert signed_root(-dp, dp_lam) == -r
    assert math.copysign(1.0, r) == math.copysign(1.0, dp) or r == 0.0
    assert abs(r) <= max(math.sqrt(abs(dp)), abs(dp) / math.sqrt(dp_lam) * 1.25) + 1e-12
    smaller = dp * (1.0 - frac)
    assert abs(signed_root(smaller, dp_lam)) <= abs(r) + 1e-12


@settings(max_examples=200, deadline=None)
@given(u=st.floats(-1.0, 1.0), p1=st.floats(-1e5, 1.5e7), p2=st.floats(-1e5, 1.5e7))
def test_valve_flow_directions(u, p1, p2):
    """Flow goes from the higher to the lower pressure of the open path."""
    P = NOMINAL.plant_vector()
    q1, q2 = flows(u, p1, p2, P)
    ps, pr = P[PS], 0.0
    if u > 0:
        assert np.sign(q1) == np.sign(ps - p1) or q1 == 0.0
        assert np.sign(q2) == np.sign(pr - p2) or q2 == 0.0
    elif u < 0:
        assert np.sign(q1) == np.sign(pr - p1) or q1 == 0.0
        assert np.sign(q2) == np.sign(ps - p2) or q2 == 0.0
    else:
        assert q1 == 0.0 and q2 == 0.0


# --- bad input never gives a traceback (issue 17) --------------------------------------

import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

from hydroservo.errors import BenchError  # noqa: E402

GOOD_ROWS = "\n".join(f"{k * 0.002:.6f},0.01,0.61,3100000.0,4100000.0" for k in range(20))
cell = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6),
                 st.just(""), st.just("1e308"), st.just("-0"))


@settings(max_examples=80, deadline=None)
@given(data=st.one_of(
    st.binary(max_size=400),
    st.lists(st.lists(cell, min_size=1, max_size=7), max_size=25).map(
        lambda rows: ("time,u,x,p1,p2\n" + "\n".join(",".join(r) for r in rows)).encode()),
    st.integers(0, 19).flatmap(lambda i: st.tuples(st.just(i), cell)).map(
        lambda ic: ("time,u,x,p1,p2\n" + "\n".join(
            (line if k != ic[0] else line.replace("0.61", ic[1]))
            for k, line in enumerate(GOOD_ROWS.splitlines()))).encode())))
def test_trace_reader_raises_only_trace_errors(data):
    from bench.traces import read_trace
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.csv"
        p.write_bytes(data)
        try:
            tr = read_trace(p)
        except BenchError as exc:
            assert "\n" not in str(exc) and str(p) in str(exc)
        else:
            assert len(tr) >= 10 and np.all(np.isfinite(tr.x))


toml_value = st.recursive(
    st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=False, allow_infinity=False),
              st.text(max_size=5), st.booleans()),
    lambda inner: st.lists(inner, max_size=3), max_leaves=6)
SWEEP_KEYS = ["design", "scenarios", "metrics", "settle", "levels", "samples", "seed", "baseline",
              "chunk", "duration", "controller", "friction", "name"]
PARAM_KEYS = ["target", "label", "relative", "levels", "values", "range", "n", "distribution",
              "mean", "sd"]


@settings(max_examples=120, deadline=None)
@given(sweep=st.dictionaries(st.sampled_from(SWEEP_KEYS), toml_value, max_size=6),
       params=st.lists(st.dictionaries(st.sampled_from(PARAM_KEYS), toml_value, max_size=5),
                       max_size=3),
       design=st.sampled_from(["oat", "grid", "monte_carlo"]))
def test_sweep_spec_parser_raises_only_sweep_errors(sweep, params, design):
    """Random specs: a SweepError or a spec within the documented limits, nothing else."""
    import bench.sweep as sw
    data = {"sweep": {"scenarios": ["position_sine_4hz"], "design": design, **sweep},
            "parameter": [{"target": "model.c", **p} for p in params]}
    try:
        spec = sw.parse_spec(data, "fuzz.toml")
    except BenchError as exc:
        assert "\n" not in str(exc)
    else:
        assert spec.n_points() * len(spec.scenarios) <= sw.MAX_CASES
        assert len(spec.cases()) == spec.n_points() * len(spec.scenarios)
