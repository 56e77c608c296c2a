"""OMSimulator (OpenModelica's FMI and SSP engine) running the bench's SSP files.

Two ways in, both tested (tests/test_omsimulator.py): the command line
``OMSimulator SYSTEM.ssp`` (:func:`run_cli`) and the Python package
``OMSimulator`` (:func:`run_python`: its ``Capi`` over libOMSimulator.so,
the file imported with ``oms_importFile``).  Both build the system from the
SSD's ``org.openmodelica`` annotation that :func:`bench.interop.ssp.write_ssp`
writes: a weakly coupled system under the fixed-step master ``oms-ma`` at the
file's step, the inline parameter values applied.  ``oms-ma`` is a Jacobi
master: every FMU steps [t_k, t_k+1) on the inputs of t_k, so its record
equals :func:`bench.interop.cosim.run_jacobi` to the 12 digits OMSimulator
prints.

What a user of OMSimulator v3.0 meets (and these runs handle):

- the command line's ``--stopTime`` is 1 s unless given, whatever the
  DefaultExperiment says, and ``--stepSize`` is not applied to an SSP (its
  step comes from the annotation);
- each communication time is written twice (event emission) unless
  ``--emitEvents=false``; :func:`read_result` keeps the last row of a time;
- the Python package's own ``SSP(path).instantiate()`` (OMSimulator 3) does
  not read the annotation and steps at its default 1 ms unless the
  instantiated model's ``setFixedStepSize(0.002)`` is called; the ``Capi``
  route used here reads it.

Where OMSimulator is (:func:`install_dir`): ``$HYDROSERVO_OMSIMULATOR`` (its
folder, with ``bin/OMSimulator`` and ``python/OMSimulator``), else an
``OMSimulator`` on ``PATH`` (its folder's parent), else
``$HYDROSERVO_INTEROP/omsimulator`` (default
``~/.cache/hydroservo-interop/omsimulator``, where
``tools/install-test-tools.sh`` builds it).
"""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from hydroservo.errors import BenchError

from bench.experiment.experiment import Record

__all__ = ["API", "install_dir", "version", "read_result", "run_cli", "run_python",
           "omsimulator_record"]

#: The two ways into OMSimulator: its command line and its Python package.
API = ("cli", "python")
#: The Python side of :func:`run_python` (runs in the child interpreter; argv: SSP file,
#: result file, stop time, System name): oms_importFile through Capi, the step read back.
_PYTHON_RUN = r'''
import ctypes, json, sys
from OMSimulator import Capi
ssp, result, stop, system = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
def check(what, status):
    if getattr(status, "value", status) != 0:
        sys.exit(f"OMSimulator {what} failed ({status})")
check("--emitEvents=false", Capi.setCommandLineOption("--emitEvents=false"))
imp = Capi.obj.oms_importFile
imp.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_char_p)]
cref = ctypes.c_char_p()
check(f"oms_importFile({ssp})", imp(ssp.encode(), ctypes.byref(cref)))
model = cref.value.decode()
get_step = Capi.obj.oms_getFixedStepSize
get_step.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_double)]
step = ctypes.c_double(-1.0)
check("oms_getFixedStepSize", get_step(f"{model}.{system}".encode(), ctypes.byref(step)))
check("setResultFile", Capi.setResultFile(model, result))
check("setStopTime", Capi.setStopTime(model, stop))
for what in ("instantiate", "initialize", "simulate", "terminate", "delete"):
    check(what, getattr(Capi, what)(model))
print("BENCH " + json.dumps({"version": Capi.getVersion(), "model": model, "step": step.value}))
'''


def install_dir(path=None) -> Path:
    """The OMSimulator folder (``bin/OMSimulator``, ``python/OMSimulator``).

    Parameters
    ----------
    path : path, optional
        The folder, or its ``bin/OMSimulator``; default: ``$HYDROSERVO_OMSIMULATOR``,
        an ``OMSimulator`` on PATH, ``$HYDROSERVO_INTEROP/omsimulator``.
    """
    tried = []
    if path is not None:
        candidates = [Path(path)]
    else:
        candidates = []
        if os.environ.get("HYDROSERVO_OMSIMULATOR"):
            candidates.append(Path(os.environ["HYDROSERVO_OMSIMULATOR"]))
        on_path = shutil.which("OMSimulator")
        if on_path:
            candidates.append(Path(on_path).resolve().parent.parent)
        interop = os.environ.get("HYDROSERVO_INTEROP", Path.home() / ".cache" / "hydroservo-interop")
        candidates.append(Path(interop) / "omsimulator")
    for c in candidates:
        home = c.parent.parent if c.name == "OMSimulator" and c.is_file() else c
        if (home / "bin" / "OMSimulator").is_file():
            return home
        tried.append(str(home))
    raise BenchError(f"OMSimulator not found (looked in {', '.join(tried)}): build it with "
                     f"`bash tools/install-test-tools.sh` (into ~/.cache/hydroservo-interop/"
                     f"omsimulator), or set HYDROSERVO_OMSIMULATOR to its folder")


def version(home=None) -> str:
    """``OMSimulator --version`` (e.g. ``OMSimulator v3.0.0.post114-gacb56d9d-linux``).

    Parameters
    ----------
    home : path, optional
        The OMSimulator folder (default :func:`install_dir`).
    """
    exe = install_dir(home) / "bin" / "OMSimulator"
    return _run([str(exe), "--version"], None, None, 60.0, f"{exe} --version").strip()


def read_result(path) -> dict:
    """{column: array} of an OMSimulator CSV result, one row per communication time (the
    last row written for a time: with event emission on, each time is written twice).

    Parameters
    ----------
    path : path
        The result file.
    """
    with open(path, newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    if len(rows) < 2:
        raise BenchError(f"{path}: OMSimulator wrote no result rows")
    header = [h.strip() for h in rows[0]]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:] if r])
    except ValueError as exc:
        raise BenchError(f"{path}: not a numeric OMSimulator result ({exc})") from None
    t = data[:, header.index("time")]
    keep = np.append(t[1:] != t[:-1], True)
    return {h: data[keep, j] for j, h in enumerate(header)}


def _env(env, extra=None):
    out = dict(os.environ if env is None else env)
    for k, v in (extra or {}).items():
        out[k] = v + (os.pathsep + out[k] if out.get(k) else "")
    return out


def _errors(text):
    return [line.strip() for line in text.splitlines() if line.lstrip().startswith("error:")]


def _run(cmd, cwd, env, timeout, what):
    try:
        proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        raise BenchError(f"{what}: no result within {timeout:g} s") from None
    log = proc.stdout + proc.stderr
    errors = _errors(log)
    if proc.returncode != 0 or errors:
        line = (errors or log.strip().splitlines() or ["(no output)"])[0 if errors else -1]
        rc = proc.returncode
        status = f"exit {rc}" if rc >= 0 else f"killed by {signal.Signals(-rc).name}"
        raise BenchError(f"{what} failed ({status}): {' '.join(line.split())}")
    return log


def run_cli(ssp, result, stop, env=None, home=None, timeout=600.0) -> str:
    """``OMSimulator SSP --stopTime=STOP --emitEvents=false --resultFile=RESULT``; returns its log.

    Parameters
    ----------
    ssp : path
        The SSP file.
    result : path
        The CSV result file to write (its folder is the working directory).
    stop : float
        Stop time, s (the command line's default is 1 s whatever the file says).
    env : dict, optional
        The environment of the run (default: this process's); e.g.
        ``{"PATH": "/usr/bin:/bin"}`` for a bare host.
    home : path, optional
        The OMSimulator folder (default :func:`install_dir`).
    timeout : float
        Seconds.
    """
    exe = install_dir(home) / "bin" / "OMSimulator"
    result = Path(result).resolve()
    cmd = [str(exe), str(Path(ssp).resolve()), f"--stopTime={stop!r}", "--emitEvents=false",
           f"--resultFile={result.name}"]
    return _run(cmd, result.parent, _env(env), timeout, f"OMSimulator {Path(ssp).name}")


def run_python(ssp, result, stop, python=None, env=None, home=None, timeout=600.0) -> dict:
    """The SSP through OMSimulator's Python package in a child interpreter.

    Imports the file with ``oms_importFile`` (the Capi route that reads the
    SSD's annotation), runs it to ``stop`` with one row per step, and reads
    back the fixed step the library took from the file.

    Parameters
    ----------
    ssp, result, stop, env, home, timeout
        As :func:`run_cli`.
    python : path, optional
        The interpreter (default this one); it needs lxml (Debian's
        ``/usr/bin/python3`` has it from ``python3-lxml``).  It gets the
        package through ``PYTHONPATH``.

    Returns
    -------
    dict
        ``version``, ``model`` (the SSD's name), ``step`` (s, from
        ``oms_getFixedStepSize``), ``log``.
    """
    from bench.interop.ssp import default_experiment
    pkg = install_dir(home) / "python"
    result = Path(result).resolve()
    script = result.with_name("run_omsimulator.py")
    script.write_text(_PYTHON_RUN)
    system = default_experiment(ssp)["system"]
    cmd = [str(python or sys.executable), str(script), str(Path(ssp).resolve()), result.name,
           repr(float(stop)), system]
    log = _run(cmd, result.parent, _env(env, {"PYTHONPATH": str(pkg)}), timeout,
               f"OMSimulator (Python, {Path(cmd[0]).name}) {Path(ssp).name}")
    line = next((x for x in log.splitlines() if x.startswith("BENCH ")), None)
    if line is None:
        raise BenchError(f"OMSimulator (Python) {Path(ssp).name}: no summary line in its output")
    return dict(json.loads(line[6:]), log=log)


def omsimulator_record(ssp, exp, api: str = "cli", env=None, python=None, home=None) -> Record:
    """A :class:`bench.experiment.experiment.Record` (the layout of
    :func:`bench.interop.cosim.run_jacobi`) from an OMSimulator run of the SSP
    written for ``exp``.

    OMSimulator writes the outputs of every FMU after each step, at t_k+1:
    row k takes the plant's and the trajectory's outputs at t_k and the
    controller's outputs after its step at t_k (written at t_k+1), so the run
    goes one step past the file's stop time.  The time column holds the times
    the tool wrote; the meta data hold the tool's version (``tool_version``)
    and, from the Python API, the fixed step the library reports (``tool_step``).

    Parameters
    ----------
    ssp : path
        An SSP file written by :func:`bench.interop.ssp.write_ssp`.
    exp : Experiment
        The experiment it was written for.
    api : str
        ``cli`` (the command line) or ``python`` (the Python package).
    env, python, home
        As :func:`run_cli` and :func:`run_python`.
    """
    from bench.interop.cosim import JACOBI_SCHEME, record_of_samples
    from bench.interop.ssp import _component_names, default_experiment
    if api not in API:
        raise ValueError(f"api {api!r}: expected one of {', '.join(API)}")
    de = default_experiment(ssp)
    n = exp.n
    stop = de["start"] + n * de["step"]
    meta = {}
    with tempfile.TemporaryDirectory(prefix="ssp_omsimulator_") as tmp:
        out = Path(tmp) / "result.csv"
        if api == "cli":
            run_cli(ssp, out, stop, env=env, home=home)
            meta["tool_version"] = version(home)
            runner = "OMSimulator's command line, SSP"
        else:
            info = run_python(ssp, out, stop, python=python, env=env, home=home)
            meta.update(tool_step=info["step"], tool_version=info["version"])
            runner = "OMSimulator's Python API (Capi, oms_importFile), SSP"
        res = read_result(out)
    times = res["time"]
    if len(times) < n + 1:
        raise BenchError(f"OMSimulator wrote {len(times)} communication times, expected {n + 1}")
    by_comp = {}
    for name, values in res.items():
        if name != "time":
            comp, var = name.rsplit(".", 2)[-2:]
            by_comp.setdefault(comp, {})[var] = values
    names = _component_names(exp, None)
    samples = {model: by_comp.get(comp, {}) for model, comp in names.items()}
    meta.update(runner=runner, master=JACOBI_SCHEME)
    return record_of_samples(exp, samples, times[:n], meta)
