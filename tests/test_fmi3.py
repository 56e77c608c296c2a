"""The FMI 3.0 plant FMUs (build_fmus3.py, fmu_src/fmi3/): HydraulicPlant3
(co-simulation) and HydraulicPlantME (Model Exchange).

- both build and validate with zero problems (fmpy.validation), as do the
  FMI 2.0 FMUs;
- HydraulicPlant3 gives the FMI 2.0 HydraulicPlant's numbers bit for bit;
- HydraulicPlantME in fmpy's own CVode solver: stick/slip, breakaway and the
  end stops as state events, agreeing with the RK4 plant; in the closed loop
  (trajectory and controller sampled at 500 Hz, bench.interop.ssp.run_me_loop) the
  result lies inside the reference tubes of bench/verify/references;
- FMU state get/set/serialize; errors reach the caller as fmi3Error with the
  message; terminate returns OK; no crash at process exit.

The FMUs are built once per session into a temporary folder by a child
process and loaded only there (pythonfmu3 finds classes by module name).
"""
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pythonfmu3", reason="pythonfmu3 not installed (pip install '.[tools]')")
fmpy = pytest.importorskip("fmpy")

from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402
from hydroservo.plant import Plant  # noqa: E402
from hydroservo.rig import nominal_rig  # noqa: E402

from bench.experiment.experiment import experiment  # noqa: E402
from bench.experiment.slots import plant_parameters  # noqa: E402
from bench.fmi.freshness import FMU_NAMES, ensure_fmus  # noqa: E402
from bench.fmi.loop import run_fmus  # noqa: E402
from bench.fmi.unit import fmu_path  # noqa: E402
from bench.interop import ssp  # noqa: E402
from bench.verify import reference as R  # noqa: E402
from bench.verify import tube  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("HydraulicPlant3", "HydraulicPlantME")
TS = 0.002
#: Closed-loop cases for the ME plant: a stuck piston under a force sine, and
#: a position sine with 30-odd stick/slip events.
ME_CASES = ("force_sine_20hz", "position_sine_8.5hz")


@pytest.fixture(scope="module")
def fmus3(tmp_path_factory):
    sys.path.insert(0, str(ROOT))
    try:
        import build_fmus3
    finally:
        sys.path.remove(str(ROOT))
    out = tmp_path_factory.mktemp("fmus3")
    problems = build_fmus3.build(MODELS, out, quiet=True)
    assert problems == {m: [] for m in MODELS}, problems
    return {m: out / f"{m}.fmu" for m in MODELS}


@pytest.fixture(scope="module")
def fmu_dir():
    return ensure_fmus(names=FMU_NAMES + ("HydraulicRig",), log=lambda *_: None)


def test_both_generations_validate_with_zero_problems(fmus3, fmu_dir):
    for m, path in fmus3.items():
        assert validate_fmu(str(path)) == [], m
        md = read_model_description(str(path))
        assert md.fmiVersion == "3.0"
    for m in FMU_NAMES + ("HydraulicRig",):
        assert validate_fmu(str(fmu_path(m, fmu_dir))) == [], m


def v_u_is_discrete(md):
    """The ME plant's input u is discrete: importers hold it between events (issue 12)."""
    u = next(x for x in md.modelVariables if x.name == "u")
    return u.causality == "input" and u.variability == "discrete"


def test_model_description_of_the_me_plant(fmus3):
    md = read_model_description(str(fmus3["HydraulicPlantME"]))
    me = md.modelExchange
    assert me is not None and md.coSimulation is None
    assert me.canGetAndSetFMUstate and me.canSerializeFMUstate
    assert not me.needsExecutionTool and not me.needsCompletedIntegratorStep
    assert md.numberOfContinuousStates == 4
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == ["x", "v", "p1", "p2"]
    assert [u.variable.name for u in md.eventIndicators] == [
        "z_slip", "z_stop_lo", "z_stop_hi", "z_break_lo", "z_break_hi"]
    assert v_u_is_discrete(md)
    v = {x.name: x for x in md.modelVariables}
    # the FMI 2.0 plant's parameter names (bench.experiment.slots.plant_parameters applies)
    for name in plant_parameters(experiment(ssp.experiment_of("force_sine_20hz").scenario)):
        if name != "n_sub":
            assert v[name].causality == "parameter", name
    units = {u.name for u in md.unitDefinitions}
    assert all(x.unit in units for x in md.modelVariables if x.type == "Float64")


def _u_signal(n=150):
    t = np.arange(n) * TS
    u = 0.03 * np.sin(2 * math.pi * 4 * t) + np.where((t > 0.1) & (t < 0.11), 0.4, 0.0)
    return np.array(list(zip(t, u)), dtype=[("time", float), ("u", float)])


def test_cs3_equals_the_fmi2_plant_bit_for_bit(fmus3, fmu_dir):
    sig = _u_signal()
    kw = dict(stop_time=(len(sig) - 1) * TS, output_interval=TS, input=sig,
              output=["x", "v", "p1", "p2", "F"])
    r3 = simulate_fmu(str(fmus3["HydraulicPlant3"]), **kw)
    r2 = simulate_fmu(str(fmu_path("HydraulicPlant", fmu_dir)), **kw)
    assert len(r3) == len(r2)
    for k in ("x", "v", "p1", "p2", "F"):
        np.testing.assert_array_equal(r3[k], r2[k], err_msg=k)
    assert np.ptp(r3["v"]) > 0


def _on_grid(r, n):
    """The rows of an fmpy result at t_k = k*TS, k = 0..n (fmpy also records
    the state events' instants; the last row at each t_k is the one after events)."""
    t = r["time"]
    rows = []
    for k in range(n + 1):
        idx = np.flatnonzero(np.isclose(t, k * TS, rtol=0, atol=1e-12))
        assert len(idx), f"no row at t = {k * TS}"
        rows.append(idx[-1])
    return r[rows]


def _rk4(u, n, x0=None):
    P = nominal_rig().plant_vector()
    pl = Plant(P, Ts=TS, x0=x0)
    rows = [pl.outputs()[:4]]
    for _ in range(n):
        pl.step(u)
        rows.append(pl.outputs()[:4])
    return np.array(rows)


def test_me_breakaway_and_sliding_match_the_rk4_plant(fmus3):
    """Open loop, u = 0.02 from rest: the fluid force builds up, the piston
    breaks away (z_break_hi), slides, stops (z_slip) and sticks again."""
    n = 150
    r = simulate_fmu(str(fmus3["HydraulicPlantME"]), stop_time=n * TS, output_interval=TS,
                     start_values={"u": 0.02}, relative_tolerance=1e-9,
                     output=["x", "v", "p1", "p2", "mode"], record_events=False)
    r = _on_grid(r, n)
    ref = _rk4(0.02, n)
    np.testing.assert_allclose(r["x"], ref[:, 0], rtol=0, atol=1e-7)
    np.testing.assert_allclose(r["v"], ref[:, 1], rtol=0, atol=2e-5)
    np.testing.assert_allclose(r["p1"], ref[:, 2], rtol=0, atol=2e3)
    modes = set(r["mode"].tolist())
    assert {0, 1} <= modes   # stuck, then sliding
    k_move = int(np.argmax(ref[:, 1] > 0))
    assert np.all(r["v"][:k_move - 1] == 0.0) and r["v"][k_move + 1] > 0


def test_me_end_stop(fmus3):
    """Sliding into the cap-end stop (z_stop_lo): x stops at 0 with v = 0, as
    the RK4 plant's inelastic impact."""
    n = 200
    r = simulate_fmu(str(fmus3["HydraulicPlantME"]), stop_time=n * TS, output_interval=TS,
                     start_values={"u": -0.3, "x0": 0.02}, relative_tolerance=1e-9,
                     output=["x", "v", "mode"])
    off_grid = np.abs(r["time"] / TS - np.round(r["time"] / TS)) > 1e-9
    assert off_grid.sum() <= 4   # breakaway at the start and the stop: two events
    r = _on_grid(r, n)
    ref = _rk4(-0.3, n, x0=0.02)
    # stuck on the stop: x and v held exactly (no chatter of stop/breakaway events)
    assert ref[-1, 0] == 0.0 and r["x"][-1] == 0.0 and r["v"][-1] == 0.0
    assert set(r["mode"][-20:].tolist()) == {0}
    hit = int(np.argmax(ref[:, 0] == 0.0))
    assert int(np.argmax(r["x"] == 0.0)) == hit
    np.testing.assert_allclose(r["x"], ref[:, 0], rtol=0, atol=1e-6)


@pytest.mark.parametrize("name,rtol", [(n, 1e-9) for n in ME_CASES]
                         + [("position_sine_8.5hz", 1e-5)])
def test_me_plant_in_the_closed_loop_stays_in_the_reference_tube(name, rtol, fmus3, fmu_dir):
    """rtol 1e-9 (bench.interop.ssp.run_me_loop's default) and fmpy's default 1e-5."""
    case = R.get_case(name)
    rec, stats = ssp.run_me_loop(case.scenario, fmus3["HydraulicPlantME"],
                                 controller=case.controller, rtol=rtol)
    ref = R.load_reference(name)
    assert not R.is_stale(ref, case), f"reference {name} is stale"
    results = tube.check_trace(ref, ssp.trace_of(rec))
    bad = [(r.tube.variable, r.tube.max_excursion, r.tube.half_width) for r in results
           if not r.passed]
    assert not bad, bad
    # and it agrees with the FMI 2.0 RK4 plant in the same (Gauss-Seidel) loop
    d = ssp.relative_difference(rec, run_fmus(case.scenario, controller=case.controller,
                                                fmu_dir=fmu_dir), ("x", "v", "p1", "p2", "F", "u"))
    assert max(d.values()) < (1e-5 if rtol <= 1e-9 else 2e-2), d
    # max |ME - reference| stays a small share of the tube half-width
    for r in results:
        t = r.tube
        got = ssp.trace_of(rec)[t.variable]
        diff = np.max(np.abs(got - np.interp(rec["time"], ref.time, ref.data[t.variable])))
        # (fmpy's default rtol 1e-5: u, through the sampled force law, uses 2/3 of the tube)
        assert diff < (0.01 if rtol <= 1e-9 else 0.75) * t.half_width, \
            (t.variable, diff, t.half_width)
    if name == "position_sine_8.5hz":
        assert stats["roots"].get("z_slip", 0) >= 10 and stats["state_events"] >= 10


def test_me_loop_with_the_fmi2_trajectory_and_controller_fmus(fmus3, fmu_dir):
    """The same loop with the Trajectory and controller as FMI 2.0 co-simulation
    FMUs (pythonfmu and pythonfmu3 in one process): the in-process numbers, bit
    for bit (the FMUs are thin wrappers of the same kernels)."""
    sc = ssp.experiment_of("position_sine_8.5hz", duration=0.4)
    a, _ = ssp.run_me_loop(sc, fmus3["HydraulicPlantME"])
    b, st = ssp.run_me_loop(sc, fmus3["HydraulicPlantME"], fmu_dir=fmu_dir)
    assert "NonlinearController" in st["controller"]
    np.testing.assert_array_equal(a.data, b.data)


def test_fmu_state_round_trip_cs3_and_me(fmus3):
    from fmpy import extract
    from fmpy.fmi3 import FMU3Model, FMU3Slave

    for model in MODELS:
        path = str(fmus3[model])
        md = read_model_description(path)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        outs = [vr[k] for k in ("x", "v", "p1", "p2", "F")]
        d = extract(path)

        def make(name):
            cls = FMU3Slave if model == "HydraulicPlant3" else FMU3Model
            f = cls(guid=md.guid, unzipDirectory=d, modelIdentifier=model, instanceName=name)
            f.instantiate()
            f.enterInitializationMode()
            f.exitInitializationMode()
            if model == "HydraulicPlantME":
                f.updateDiscreteStates()
                f.enterContinuousTimeMode()
            return f

        def run(f, k0, k1):
            rows = []
            for k in range(k0, k1):
                u = 0.03 * math.sin(0.1 * k) + (0.3 if k == 20 else 0.0)
                if model == "HydraulicPlant3":
                    f.setFloat64([vr["u"]], [u])
                    f.doStep(k * TS, TS)
                else:  # an explicit Euler step of the ME plant (enough for the state test)
                    f.enterEventMode()
                    f.setFloat64([vr["u"]], [u])
                    f.updateDiscreteStates()
                    f.enterContinuousTimeMode()
                    import ctypes
                    x = (ctypes.c_double * 4)()
                    dx = (ctypes.c_double * 4)()
                    for j in range(20):
                        f.getContinuousStates(x, 4)
                        f.getContinuousStateDerivatives(dx, 4)
                        f.setContinuousStates((ctypes.c_double * 4)(
                            *[x[i] + 1e-4 * dx[i] for i in range(4)]), 4)
                        f.setTime(k * TS + (j + 1) * 1e-4)
                rows.append(f.getFloat64(outs))
            return np.array(rows)

        a = make("a")
        run(a, 0, 15)
        st = a.getFMUState()
        first = run(a, 15, 40)
        a.setFMUState(st)
        np.testing.assert_array_equal(run(a, 15, 40), first, err_msg=model)
        blob = a.serializeFMUState(st)
        a.freeFMUState(st)
        a.terminate()
        a.freeInstance()
        b = make("b")
        st2 = b.deserializeFMUState(blob)
        b.setFMUState(st2)
        np.testing.assert_array_equal(run(b, 15, 40), first, err_msg=f"{model} deserialized")
        b.terminate()   # returns fmi3OK (pythonfmu3 0.3.4 alone returns fmi3Fatal)
        b.freeInstance()


def test_bad_parameter_is_an_error_with_the_message(fmus3):
    from fmpy.fmi1 import FMICallException
    with pytest.raises(FMICallException) as exc:
        simulate_fmu(str(fmus3["HydraulicPlant3"]), stop_time=0.01, output_interval=TS,
                     start_values={"x0": 5.0}, logger=lambda *a: None)
    assert "Error" in str(exc.value) or "3" in str(exc.value)
    msgs = []

    def logger(env, status, category, message):
        msgs.append((status, message.decode() if isinstance(message, bytes) else message))

    with pytest.raises(FMICallException):
        simulate_fmu(str(fmus3["HydraulicPlantME"]), stop_time=0.01, output_interval=TS,
                     start_values={"x0": -1.0}, logger=logger)
    assert any(s == 3 and "x0" in m and "stroke" in m for s, m in msgs), msgs


def test_no_crash_at_process_exit(fmus3):
    """pythonfmu3 0.3.4 corrupted the heap at exit after an ME run (its library
    destructor resets a static shared_ptr already destroyed); the shim fixes it."""
    code = textwrap.dedent(f"""
        from fmpy import simulate_fmu
        import hydroservo
        for m in ({str(fmus3['HydraulicPlantME'])!r}, {str(fmus3['HydraulicPlant3'])!r}):
            r = simulate_fmu(m, stop_time=0.03, output_interval=0.002, start_values={{"u": 0.02}})
        print("ok")
    """)
    for _ in range(3):
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=300, cwd=ROOT)
        assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), \
            (proc.returncode, proc.stdout[-500:], proc.stderr[-2000:])
        assert "corrupted" not in proc.stderr


def test_ecos_runs_the_fmi3_cs_plant_like_the_fmi2_plant(fmus3, fmu_dir):
    """Ecos (ecospy) imports FMI 3.0 co-simulation: HydraulicPlant3 next to the
    FMI 2.0 HydraulicPlant, same command, same numbers bit for bit."""
    try:
        from ecospy.EcosSimulation import EcosSimulation
        from ecospy.EcosSimulationStructure import EcosSimulationStructure
    except Exception as exc:
        pytest.skip(f"ecospy cannot be loaded (Debian libtbb12: .ci/install-tools.sh): {exc}")
    ss = EcosSimulationStructure()
    ss.add_model("p3", str(fmus3["HydraulicPlant3"]))
    ss.add_model("p2", str(fmu_path("HydraulicPlant", fmu_dir)))
    ss.add_parameter_set("p", {"p3::u": 0.03, "p2::u": 0.03, "p3::x0": 0.3, "p2::x0": 0.3})
    sim = EcosSimulation(structure=ss, step_size=TS)
    rows = []
    try:
        assert sim.init(0.0, "p")
        for _ in range(120):
            sim.step(1)
            rows.append([sim.get_real(f"{p}::{v}") for p in ("p3", "p2")
                         for v in ("x", "v", "p1", "p2", "F")])
        sim.terminate()
    finally:
        sim.free()
    a = np.array(rows)
    np.testing.assert_array_equal(a[:, :5], a[:, 5:])
    assert a[-1, 0] > 0.3
