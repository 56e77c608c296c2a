"""Life cycle and time of the co-simulation FMUs (issue 17, item 7).

The FMI 2.0 / 3.0 state machine (instantiated -> initialization mode -> step
mode -> terminated; reset returns to instantiated) and the communication
points are checked by the shared glue (``fmu_src/common/hydroservo_fmu.py``):

- doStep before exitInitializationMode or after terminate is fmi2Error (fmpy
  raises FMICallException) with a message naming the call and the state;
- doStep(t, h) must continue the last step (backwards or skipping ahead is an
  error; the first step starts at the start time; after a restored FMU state,
  at the restored time);
- 0 < h <= MAX_STEP = 1 s: h = 2000 s is refused at once (it used to integrate
  for 35 s and return OK), h <= 0 too;
- continuous stepping, h = MAX_STEP, and reset -> re-initialise -> step from
  the start time keep working.

The FMUs are built into a temporary folder by a ``build_fmus.py`` subprocess,
and every scenario runs in one child process per model (a fresh interpreter:
pythonfmu FMUs share one interpreter per process, and fmpy keeps one static
logger proxy per process).  The child prints one JSON line of outcomes.
"""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("fmpy")

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[1]
FMI2 = ["HydraulicPlant", "NonlinearController"]
FMI3 = ["HydraulicPlant3"]
TS = 0.002

_CHILD = textwrap.dedent(r'''
    import ctypes, json, math, sys, time
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException

    path, fmi3 = sys.argv[1], sys.argv[2] == "3"
    md = read_model_description(path)
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output"
            and v.type in ("Real", "Float64")]
    d = extract(path)
    LOG = []
    TS = 0.002
    count = [0]

    if fmi3:
        from fmpy.fmi3 import FMU3Slave

        def logger(env, status, category, message):
            LOG.append((int(status), (message or b"").decode()))

        def new():
            count[0] += 1
            f = FMU3Slave(guid=md.guid, unzipDirectory=d,
                          modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"i{count[0]}")
            f.instantiate(loggingOn=True, logMessage=logger)
            return f

        def init(f, start=0.0):
            f.enterInitializationMode(startTime=start)
            f.exitInitializationMode()

        def step(f, t, h):
            f.doStep(t, h)

        def get(f):
            return list(f.getFloat64(outs))

        def setup(f, start=0.0):
            pass
    else:
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                               fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        from fmpy import calloc, free
        from fmpy.logging import addLoggerProxy

        def _log(env, inst, status, category, message):
            LOG.append((int(status), message.decode()))

        KEEP = (fmi2CallbackLoggerTYPE(_log), fmi2CallbackAllocateMemoryTYPE(calloc),
                fmi2CallbackFreeMemoryTYPE(free))
        CBS = []

        def new():
            count[0] += 1
            cb = fmi2CallbackFunctions()
            cb.logger, cb.allocateMemory, cb.freeMemory = KEEP
            cb.componentEnvironment = None
            addLoggerProxy(ctypes.byref(cb))
            CBS.append(cb)
            f = FMU2Slave(guid=md.guid, unzipDirectory=d,
                          modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"i{count[0]}")
            f.instantiate(callbacks=cb)
            return f

        def setup(f, start=0.0):
            f.setupExperiment(startTime=start)

        def init(f, start=0.0):
            f.setupExperiment(startTime=start)
            f.enterInitializationMode()
            f.exitInitializationMode()

        def step(f, t, h):
            f.doStep(t, h)

        def get(f):
            return list(f.getReal(outs))

    def call(fn, *args):
        """(status, [error messages logged by the call])"""
        n = len(LOG)
        try:
            fn(*args)
            status = 0
        except FMICallException as exc:
            status = int(exc.status)
        return status, [m for s, m in LOG[n:] if s >= 3]

    def run(f, k0, k1, t0=0.0):
        for k in range(k0, k1):
            step(f, t0 + k * TS, TS)

    R = {}

    # continuous stepping (k * TS, as the bench's masters) is OK; so is h = MAX_STEP
    f = new(); init(f)
    R["continuous"] = call(run, f, 0, 200)
    R["max_step"] = call(step, f, 200 * TS, 1.0)
    R["after_max_step"] = call(step, f, 200 * TS + 1.0, TS)

    # doStep after terminate: refused, state unchanged
    f = new(); init(f); run(f, 0, 20)
    before = get(f)
    R["terminate"] = call(f.terminate)
    R["after_terminate"] = call(step, f, 20 * TS, TS)
    R["after_terminate_unchanged"] = get(f) == before
    R["terminate_again"] = call(f.terminate)

    # doStep before initialization, and in initialization mode
    f = new(); setup(f)
    R["before_init"] = call(step, f, 0.0, TS)
    if fmi3:
        f.enterInitializationMode(startTime=0.0)
    else:
        f.enterInitializationMode()
    R["in_init"] = call(step, f, 0.0, TS)
    R["enter_twice"] = (call(f.enterInitializationMode) if not fmi3
                        else call(f.enterInitializationMode, None, 0.0))
    f.exitInitializationMode()
    R["after_refusals_first_step"] = call(step, f, 0.0, TS)

    # communication points
    f = new(); init(f); run(f, 0, 10)
    before = get(f)
    R["backwards"] = call(step, f, 5 * TS, TS)
    R["skip"] = call(step, f, 20 * TS, TS)
    R["nan_time"] = call(step, f, math.nan, TS)
    R["points_unchanged"] = get(f) == before
    R["continue"] = call(step, f, 10 * TS, TS)
    f = new(); init(f)
    R["first_not_at_start"] = call(step, f, 1.0, TS)
    f = new(); init(f, start=1.5)
    R["start_1_5"] = call(run, f, 0, 10, 1.5)

    # step size bounds: refused before integrating
    f = new(); init(f); run(f, 0, 5)
    w = time.perf_counter()
    R["h_2000"] = call(step, f, 5 * TS, 2000.0)
    R["h_2000_seconds"] = time.perf_counter() - w
    R["h_0"] = call(step, f, 5 * TS, 0.0)
    R["h_neg"] = call(step, f, 5 * TS, -TS)
    R["h_nan"] = call(step, f, 5 * TS, math.nan)
    R["h_after"] = call(step, f, 5 * TS, TS)

    # reset -> re-initialise -> step from the start time
    f = new(); init(f); run(f, 0, 30)
    R["reset"] = call(f.reset)
    init(f)
    # (FMI 3.0: pythonfmu3 does not pass startTime, the first step would set it)
    R["reset_old_time"] = None if fmi3 else call(step, f, 30 * TS, TS)
    R["reset_from_start"] = call(run, f, 0, 20)

    # FMU state: the next step continues the restored time
    f = new(); init(f); run(f, 0, 10)
    st = f.getFMUState() if fmi3 else f.getFMUstate()
    run(f, 10, 20)
    (f.setFMUState if fmi3 else f.setFMUstate)(st)
    R["restore_continue"] = call(run, f, 10, 20)
    (f.setFMUState if fmi3 else f.setFMUstate)(st)
    R["restore_old_end"] = call(step, f, 20 * TS, TS)
    blob = (f.serializeFMUState if fmi3 else f.serializeFMUstate)(st)
    g = new(); init(g)
    st2 = (g.deserializeFMUState if fmi3 else g.deSerializeFMUstate)(blob)
    (g.setFMUState if fmi3 else g.setFMUstate)(st2)
    R["deserialized_continue"] = call(run, g, 10, 20)

    print(json.dumps(R))
    sys.stdout.flush()
    import os
    os._exit(0)   # skip pythonfmu's teardown at exit (not under test here)
''')


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus_lifecycle")
    names = FMI2 + FMI3
    proc = subprocess.run([sys.executable, str(ROOT / "build_fmus.py"), "--out", str(out),
                           "-q", *names], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0 and "pythonfmu3" in proc.stdout + proc.stderr:
        names = FMI2
        proc = subprocess.run([sys.executable, str(ROOT / "build_fmus.py"), "--out", str(out),
                               "-q", *names], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return {m: out / f"{m}.fmu" for m in names}


_RESULTS = {}


@pytest.fixture
def outcomes(built, request):
    model = request.param
    if model not in built:
        pytest.skip(f"{model} not built (pythonfmu3 missing)")
    if model not in _RESULTS:
        proc = subprocess.run([sys.executable, "-c", _CHILD, str(built[model]),
                               "3" if model in FMI3 else "2"],
                              capture_output=True, text=True, cwd=ROOT, timeout=300)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        assert proc.returncode == 0 and lines, proc.stdout + proc.stderr
        _RESULTS[model] = json.loads(lines[-1])
    return model, _RESULTS[model]


ALL = FMI2 + FMI3
by_model = pytest.mark.parametrize("outcomes", ALL, indirect=True)


def _error(r, *fragments):
    status, msgs = r
    assert status == 3, r
    assert msgs and all(any(fr in m for m in msgs) for fr in fragments), r


def _ok(r):
    assert r == [0, []], r


@by_model
def test_continuous_stepping_and_max_step_are_ok(outcomes):
    _, r = outcomes
    _ok(r["continuous"])
    _ok(r["max_step"])
    _ok(r["after_max_step"])


@by_model
def test_do_step_after_terminate_is_an_error_naming_the_state(outcomes):
    model, r = outcomes
    gen = "3" if model in FMI3 else "2"
    _ok(r["terminate"])
    _error(r["after_terminate"], f"fmi{gen}DoStep", "'terminated'")
    assert r["after_terminate_unchanged"] is True
    _error(r["terminate_again"], f"fmi{gen}Terminate", "'terminated'")


@by_model
def test_do_step_before_initialization_is_an_error(outcomes):
    _, r = outcomes
    _error(r["before_init"], "DoStep", "'instantiated'")
    _error(r["in_init"], "DoStep", "'initialization mode'")
    _error(r["enter_twice"], "EnterInitializationMode", "'initialization mode'")
    _ok(r["after_refusals_first_step"])


@by_model
def test_communication_point_must_continue_the_last_step(outcomes):
    model, r = outcomes
    _error(r["backwards"], "steps backwards", "ended at 0.02")
    _error(r["skip"], "skips ahead")
    _error(r["nan_time"], "not a finite number")
    assert r["points_unchanged"] is True
    _ok(r["continue"])
    if model in FMI3:   # pythonfmu3 0.3.4 does not pass startTime: the first step sets it
        _ok(r["first_not_at_start"])
    else:
        _error(r["first_not_at_start"], "start time 0.0")
    _ok(r["start_1_5"])


@by_model
def test_step_size_is_bounded_and_refused_at_once(outcomes):
    _, r = outcomes
    _error(r["h_2000"], "h = 2000.0 s", "1.0 s")
    assert r["h_2000_seconds"] < 1.0, r["h_2000_seconds"]
    for key in ("h_0", "h_neg", "h_nan"):
        _error(r[key], "must be > 0")
    _ok(r["h_after"])


@by_model
def test_reset_then_initialise_steps_from_the_start_time(outcomes):
    model, r = outcomes
    _ok(r["reset"])
    if model not in FMI3:   # FMI 3.0: the first step sets the start time (see above)
        _error(r["reset_old_time"], "first step must start at the start time")
    _ok(r["reset_from_start"])


@by_model
def test_restored_state_continues_at_the_restored_time(outcomes):
    _, r = outcomes
    _ok(r["restore_continue"])
    _error(r["restore_old_end"], "skips ahead")
    _ok(r["deserialized_continue"])


@pytest.mark.parametrize("model", ALL)
def test_documentation_states_the_step_bound(built, model):
    import zipfile
    if model not in built:
        pytest.skip(f"{model} not built (pythonfmu3 missing)")
    with zipfile.ZipFile(built[model]) as z:
        page = z.read("documentation/index.html").decode()
    assert "0 &lt; h &le; 1 s" in page and "Life cycle and time" in page
    # the documented bound is the one enforced (read, not imported: the FMUs'
    # helper modules must not be imported into a process that loads FMUs)
    src = (ROOT / "fmu_src" / "common" / "hydroservo_fmu.py").read_text(encoding="utf-8")
    assert "\nMAX_STEP = 1.0\n" in src
