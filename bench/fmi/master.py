"""The fmpy co-simulation master: Trajectory -> controller <-> HydraulicPlant.

The master loads the FMUs of ``build/fmus`` (extracted once per process),
maps a :class:`bench.experiment.scenarios.Scenario`, a rig and a controller choice to
FMU parameters, and steps all three at Ts = 1/rate with the sampled-data
convention of ``docs/INTERFACES.md`` (Gauss-Seidel, order trajectory ->
controller -> plant):

    for k = 0 .. n-1, t_k = k*Ts:
        read the trajectory's references and the plant's outputs at t_k
        set the controller's inputs, controller.doStep(t_k, Ts), read u_k
        set the plant's u = u_k, plant.doStep(t_k, Ts), trajectory.doStep(t_k, Ts)

Row k of the record holds the samples at t_k and u_k.

Speed: value references, ctypes arrays and the FMI function pointers are
prepared once; every exchange is one ``fmi2GetReal``/``fmi2SetReal`` call
that reads or writes the record row in place (the record's columns are laid
out so that each FMU's outputs and the controller's inputs are contiguous),
so no Python value crosses the FMI boundary one by one.

:func:`run_in_process` runs the same experiment with
:func:`hydroservo.closed_loop.simulate` and returns the same
:class:`Record`, so the two can be compared sample by sample.

FMU failures: every FMI status above warning is turned into a
:class:`hydroservo.errors.BenchError` (a :class:`ParameterError` when the FMU
rejected a parameter) that carries the message the FMU logged, so the
command line prints one line instead of a traceback.
"""
import ast
import atexit
import ctypes
import math
import re
import shutil
import time as _time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hydroservo import controller as ctl
from hydroservo import errors as _errors
from hydroservo import trajectory as traj
from hydroservo.closed_loop import COLUMNS as CORE_COLUMNS
from hydroservo.closed_loop import simulate
from hydroservo.errors import BenchError, ParameterError
from hydroservo.parameters import EFFECTS_OFF
from hydroservo.plant import check_plant_parameters, substeps
from hydroservo.rig import Rig, load_rig

ROOT = Path(__file__).resolve().parents[2]
#: Where build_fmus.py puts the FMUs.
DEFAULT_FMU_DIR = ROOT / "build" / "fmus"
FMU_NAMES = ("Trajectory", "HydraulicPlant", "NonlinearController", "LinearController")
#: How the loop is coupled (recorded in every sidecar).
MASTER_SCHEME = ("Gauss-Seidel, trajectory -> controller -> plant, fixed step Ts = 1/rate; "
                 "row k = samples at t_k and u_k computed from them (docs/INTERFACES.md)")

#: Which FMU runs which controller choice.
CONTROLLER_FMU = {"nonlinear": "NonlinearController", "force": "NonlinearController",
                  "p": "LinearController", "pd": "LinearController"}

# --- the FMUs' variables (docs/INTERFACES.md) -----------------------------------
PLANT_OUTPUTS = ("x", "v", "p1", "p2", "F")
TRAJ_OUTPUTS = traj.OUTPUTS  # x_ref, v_ref, a_ref, j_ref, F_ref, F_ref_dot, u_ref
CONTROLLER_IO = {
    # inputs (plant-sourced first, then trajectory-sourced), outputs recorded (u first)
    "NonlinearController": (("x", "p1", "p2", "x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot"),
                            ("u", "v_est", "F_d", "a_est")),
    "LinearController": (("x", "x_ref", "v_ref", "u_ref"), ("u", "v_est")),
}
#: Record columns, in order: the core's columns where the FMUs have them, then extras.
FMU_COLUMNS = ("time", "u", "x", "p1", "p2", "v", "F", "x_ref", "v_ref", "a_ref", "j_ref",
               "F_ref", "F_ref_dot", "u_ref", "v_est", "F_d", "a_est")


@dataclass
class Record:
    """A closed-loop record: ``data[k, j]`` is column ``columns[j]`` at sample k."""

    columns: tuple
    data: np.ndarray
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name):
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"record has no column '{name}' (has {', '.join(self.columns)})") from None

    def __contains__(self, name):
        return name in self.columns

    def __len__(self):
        return self.data.shape[0]

    def as_columns(self):
        """{name: column array} (views)."""
        return {c: self.data[:, j] for j, c in enumerate(self.columns)}


# --- experiment setup shared by both runners --------------------------------------

@dataclass(frozen=True)
class Experiment:
    """Everything one run needs, as the core's vectors and the FMUs' parameters."""

    scenario: object
    rig: Rig
    controller: str
    friction: str
    Ts: float
    n: int
    n_sub: int
    P: np.ndarray
    Pc: np.ndarray
    Pt: np.ndarray
    y0: np.ndarray
    controller_fmu: str

    def columns(self):
        cols = list(FMU_COLUMNS)
        if self.controller_fmu == "LinearController":
            cols = [c for c in cols if c not in ("F_d", "a_est")]
        return tuple(cols)

    def describe(self):
        return {"scenario": self.scenario.name, "description": self.scenario.description,
                "controller": self.controller, "friction": self.friction,
                "rig": self.rig.source, "rate": 1.0 / self.Ts, "duration": (self.n - 1) * self.Ts,
                "samples": self.n, "n_sub": self.n_sub}


def experiment(scenario, rig=None, controller=None, friction=None, duration=None):
    """Resolve a scenario on a rig (default nominal) with a controller choice."""
    if rig is None or isinstance(rig, (str, Path)):
        rig = load_rig(rig)
    if duration is not None:
        if not duration > 0:
            raise BenchError(f"duration = {duration!r} s must be > 0")
        scenario = replace(scenario, duration=float(duration))
    controller = controller or scenario.controller
    friction = friction or scenario.friction
    Pc = scenario.controller_vector(rig, controller, friction)
    P = rig.plant_vector()
    check_plant_parameters(P.tolist())  # Python floats: plain reprs in the message
    Ts = rig.Ts
    return Experiment(scenario, rig, controller, friction, Ts, scenario.n_samples(Ts),
                      substeps(P, Ts), P, Pc, scenario.trajectory_vector(),
                      scenario.initial_state(P), CONTROLLER_FMU[controller])


def plant_parameters(exp):
    """HydraulicPlant parameters {name: value} (ints for Integer variables)."""
    r = exp.rig
    out = {k: r[k] for k in ("stroke", "bore", "rod", "V10", "V20", "mass", "ps", "pr", "beta",
                             "c1", "c2", "c3", "c4", "u_max", "coulomb_pos", "coulomb_neg",
                             "viscous")}
    out["dp_lam"] = EFFECTS_OFF["dp_lam"]
    out["p_floor"] = EFFECTS_OFF["p_floor"]
    out["n_sub"] = int(exp.n_sub)
    out["x0"], out["v0"], out["p1_0"], out["p2_0"] = (float(v) for v in exp.y0[:4])
    return out


def controller_parameters(exp):
    """Parameters of the controller FMU, from the scenario's Pc (same numbers as in process)."""
    Pc = exp.Pc
    if exp.controller_fmu == "LinearController":
        kV = Pc[ctl.KV_LIN] if int(Pc[ctl.LAW]) == ctl.PD_LAW else 0.0
        return {"kP": Pc[ctl.KP_LIN], "kV": kV, "u_max": Pc[ctl.C_UMAX], "obs_f": Pc[ctl.OBS_F]}
    r = exp.rig
    out = {"stroke": Pc[ctl.C_STROKE], "bore": r["bore"], "rod": r["rod"],
           "V10": Pc[ctl.C_V10], "V20": Pc[ctl.C_V20], "mass": Pc[ctl.C_MASS],
           "ps": Pc[ctl.C_PS], "pr": Pc[ctl.C_PR], "beta": Pc[ctl.C_BETA],
           "c1": Pc[ctl.C_C1], "c2": Pc[ctl.C_C2], "c3": Pc[ctl.C_C3], "c4": Pc[ctl.C_C4],
           "u_max": Pc[ctl.C_UMAX], "kF": Pc[ctl.KF], "kp": Pc[ctl.KP], "kv": Pc[ctl.KV],
           "law": int(Pc[ctl.LAW]), "friction": int(Pc[ctl.FRICTION]),
           "coulomb_pos": Pc[ctl.C_FC_POS], "coulomb_neg": Pc[ctl.C_FC_NEG],
           "v_eps": Pc[ctl.V_EPS], "obs_f": Pc[ctl.OBS_F], "dp_min": Pc[ctl.DP_MIN]}
    for i in range(ctl.N_TABLE):
        out[f"g_v_{i}"] = Pc[ctl.G_V + i]
        out[f"g_f_{i}"] = Pc[ctl.G_F + i]
    return out


def trajectory_parameters(exp):
    """Trajectory parameters from the scenario's Pt slots."""
    Pt = exp.Pt
    out = {"kind": int(Pt[traj.KIND]), "x0": Pt[traj.X0], "amp": Pt[traj.AMP],
           "freq": Pt[traj.FREQ], "f0": Pt[traj.F0], "famp": Pt[traj.FAMP],
           "ffreq": Pt[traj.FFREQ], "n_moves": int(Pt[traj.N_MOVES]),
           "u_off": Pt[traj.U_OFF], "u_amp": Pt[traj.U_AMP], "u_f0": Pt[traj.U_F0],
           "u_f1": Pt[traj.U_F1], "u_T": Pt[traj.U_T],
           "u_prbs": Pt[traj.U_PRBS], "u_prbs_dt": Pt[traj.U_PRBS_DT]}
    for i in range(traj.MAX_MOVES):
        out[f"move_t_{i}"] = Pt[traj.MOVES + 3 * i]
        out[f"move_d_{i}"] = Pt[traj.MOVES + 3 * i + 1]
        out[f"move_T_{i}"] = Pt[traj.MOVES + 3 * i + 2]
    return out


# --- in process ------------------------------------------------------------------

def run_in_process(scenario, rig=None, controller=None, friction=None, duration=None):
    """The same experiment through hydroservo.closed_loop.simulate: a Record
    with the columns the FMU run has (the *_true columns dropped: no sensors)."""
    exp = scenario if isinstance(scenario, Experiment) else experiment(
        scenario, rig, controller, friction, duration)
    rec = simulate(exp.P, exp.Pc, exp.Pt, exp.y0, initial_mode(exp), exp.n, exp.Ts, exp.n_sub)
    cols = [c for c in exp.columns() if c in CORE_COLUMNS]
    data = rec[:, [CORE_COLUMNS.index(c) for c in cols]]
    meta = dict(exp.describe(), runner="in-process (hydroservo.closed_loop.simulate)")
    return Record(tuple(cols), np.ascontiguousarray(data), meta)


def initial_mode(exp):
    """Mechanical mode at the start: moving with v0, else stuck or sliding at rest."""
    from hydroservo.friction import mode_at_rest
    from hydroservo.plant import fluid_force
    y = np.asarray(exp.y0, float)
    if y[1] > 0:
        return 1
    if y[1] < 0:
        return -1
    return int(mode_at_rest(fluid_force(y, exp.P), y[0], exp.P))


# --- FMUs --------------------------------------------------------------------------

_EXTRACTED = {}  # (path, mtime_ns, size) -> (unzipdir, model description)


def _cleanup():
    for unzipdir, _ in _EXTRACTED.values():
        shutil.rmtree(unzipdir, ignore_errors=True)
    _EXTRACTED.clear()


atexit.register(_cleanup)


def fmu_path(name, fmu_dir=None):
    d = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    p = d / f"{name}.fmu"
    if not p.is_file():
        raise BenchError(f"{p}: FMU not found (build the FMUs with `python build_fmus.py`)")
    return p


def load_fmu(path):
    """(unzipdir, model description) of an FMU, extracted once per process."""
    from fmpy import extract, read_model_description
    path = Path(path).resolve()
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _EXTRACTED:
        try:
            md = read_model_description(str(path), validate=False)
        except Exception as exc:  # fmpy raises plain Exceptions for broken archives
            raise BenchError(f"{path}: not a readable FMU ({exc})") from None
        if md.coSimulation is None:
            raise BenchError(f"{path}: not a co-simulation FMU")
        _EXTRACTED[key] = (extract(str(path)), md)
    return _EXTRACTED[key]


_STATUS = {0: "OK", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}
_PY_EXC = re.compile(r"Fatal py exception encountered:.*?(\w+)\((['\"])(.*)\2\)\s*$", re.S)


def _fmu_message(raw):
    """The exception text of a pythonfmu 'Fatal py exception encountered: ...' log line."""
    text = raw.strip()
    m = _PY_EXC.search(text)
    if m:
        try:
            msg = ast.literal_eval(m.group(2) + m.group(3) + m.group(2))
        except (ValueError, SyntaxError):
            msg = m.group(3)
        return m.group(1), msg
    return None, " ".join(text.split())


_LOG_SINK = {}    # instance name -> FmuUnit receiving its log messages
_LOGGER = []      # the one ctypes logger callback (kept alive)


def _dispatch_log(env, instance, status, category, message):
    name = (instance or b"").decode("utf-8", "replace")
    entry = (int(status), (category or b"").decode("utf-8", "replace"),
             (message or b"").decode("utf-8", "replace"))
    unit = _LOG_SINK.get(name)
    log = unit.log if unit is not None else _ORPHAN_LOG
    if len(log) < _MAX_LOG or entry[0] >= 2:  # a chatty FMU cannot fill the memory
        log.append(entry if unit is not None else (name,) + entry)


_ORPHAN_LOG = []  # messages of instances the master does not know
_MAX_LOG = 1000


def _c_logger():
    from fmpy.fmi2 import fmi2CallbackLoggerTYPE
    if not _LOGGER:
        _LOGGER.append(fmi2CallbackLoggerTYPE(_dispatch_log))
    return _LOGGER[0]


class FmuUnit:
    """One instantiated FMU with its value references and raw FMI entry points."""

    def __init__(self, name, path, instance_name=None, logging_on=True):
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions)
        from fmpy import calloc, free
        from fmpy.logging import addLoggerProxy

        self.name = name
        self.path = Path(path)
        unzipdir, md = load_fmu(path)
        self.md = md
        self.variables = {v.name: v for v in md.modelVariables}
        self.log = []           # (status, category, message) of this instance
        self.status = 0         # worst status seen
        self.instantiated = False
        self.initialized = False

        self.instance_name = instance_name or name
        _LOG_SINK[self.instance_name] = self
        cb = fmi2CallbackFunctions()
        cb.logger = _c_logger()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        # fmpy's proxy formats the variadic message; it keeps one Python logger
        # for the whole process, so messages are dispatched by instance name
        addLoggerProxy(ctypes.byref(cb))
        self._callbacks = cb
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=self.instance_name)
        try:
            self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)
        except Exception:
            raise self._error("fmi2Instantiate", 3, "could not be instantiated") from None
        self.instantiated = True
        self.c = self.fmu.component
        # Raw entry points with plain address arguments (no per-call conversions).
        # PYFUNCTYPE keeps the GIL across the call: the FMU's Python code runs
        # in this interpreter and takes the GIL straight back anyway.
        lib = self.fmu.dll
        proto_rw = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p,
                                     ctypes.c_size_t, ctypes.c_void_p)
        proto_step = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double,
                                       ctypes.c_double, ctypes.c_int)
        self.get_real = proto_rw(("fmi2GetReal", lib))
        self.set_real = proto_rw(("fmi2SetReal", lib))
        self.do_step = proto_step(("fmi2DoStep", lib))

    # -- variables
    def var(self, name, causality=None):
        v = self.variables.get(name)
        if v is None:
            raise BenchError(f"{self.path}: FMU {self.name} has no variable '{name}' "
                             f"(docs/INTERFACES.md names it)")
        if causality is not None and v.causality not in causality:
            raise BenchError(f"{self.path}: variable '{name}' of {self.name} is "
                             f"{v.causality}, expected {'/'.join(causality)}")
        return v

    def vr_array(self, names, causality=None):
        vrs = [self.var(n, causality).valueReference for n in names]
        arr = (ctypes.c_uint * len(vrs))(*vrs)
        return arr, len(vrs)

    def set_parameters(self, values, optional=()):
        """Set parameter values by name (Real or Integer as the FMU declares).

        Names in ``optional`` may be missing from the FMU while their value is 0
        (features an older FMU does not have and the experiment does not use).
        """
        reals, ints = [], []
        for name, val in values.items():
            if name in optional and name not in self.variables and val == 0:
                continue
            v = self.var(name, ("parameter",))
            if v.type == "Real":
                reals.append((v.valueReference, float(val)))
            elif v.type in ("Integer", "Enumeration"):
                if float(val) != int(val):
                    raise ParameterError(f"{self.name}: parameter {name} = {val!r} must be an integer")
                ints.append((v.valueReference, int(val)))
            elif v.type == "Boolean":
                ints.append((v.valueReference, int(bool(val))))
            else:
                raise BenchError(f"{self.name}: parameter {name} has type {v.type}")
        try:
            if reals:
                self.fmu.setReal([r[0] for r in reals], [r[1] for r in reals])
            if ints:
                self.fmu.setInteger([i[0] for i in ints], [i[1] for i in ints])
        except Exception as exc:
            raise self._error("setting parameters", getattr(exc, "status", 3)) from None

    def setup(self, stop_time):
        """fmi2SetupExperiment (start 0, the experiment's stop time)."""
        try:
            self.fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
        except Exception as exc:
            raise self._error("fmi2SetupExperiment", getattr(exc, "status", 3)) from None
        self.set_up = True

    def initialize(self, Ts=None, stop_time=None):
        """Enter and exit initialization mode (the FMU applies its parameters),
        after fmi2SetupExperiment(0, stop_time) if :meth:`setup` was not called."""
        if not getattr(self, "set_up", False):
            self.setup(stop_time)
        try:
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
        except Exception as exc:
            raise self._error("initialization", getattr(exc, "status", 3)) from None
        self.initialized = True
        if any(m[0] >= 2 for m in self.log):
            # stock pythonfmu reports OK here and fails at the first doStep
            raise self._error("initialization", max(m[0] for m in self.log))

    # -- errors
    def fail(self, status, what, t=None):
        """Status of a raw call: warnings are kept, anything worse raises."""
        self.status = max(self.status, status)
        if status <= 1:
            return
        when = f" at t = {t:.6g} s" if t is not None else ""
        raise self._error(f"{what}{when}", status)

    def _error(self, what, status, default="failed"):
        self.status = max(self.status, status)
        bad = [m for m in self.log if m[0] >= 2] or self.log
        kind, msg = (None, default)
        if bad:  # the first error is the cause; later ones are its consequences
            kind, msg = _fmu_message(bad[0][2])
        cls = getattr(_errors, kind, None) if kind else None
        if not (isinstance(cls, type) and issubclass(cls, BenchError)):
            cls = ParameterError if "initialization" in what or "parameters" in what else BenchError
        return cls(f"FMU {self.name} ({_STATUS.get(status, status)} in {what}): {msg}")

    def warnings(self):
        return [m for s, _, m in self.log if s == 1]

    # -- teardown
    def close(self):
        """Terminate (unless the FMU failed fatally) and free the instance."""
        if _LOG_SINK.get(self.instance_name) is self:
            del _LOG_SINK[self.instance_name]
        if not self.instantiated:
            return
        self.instantiated = False
        try:
            if self.initialized and self.status < 3:
                self.fmu.terminate()
        except Exception:
            pass
        finally:
            if self.status < 4:
                # pythonfmu frees its Python object on a fatal error already;
                # freeing the instance again would touch freed memory
                self.fmu.fmi2FreeInstance(self.c)
            self.fmu.freeLibrary()


class FmuLoop:
    """The three instantiated FMUs of one experiment, ready to run."""

    def __init__(self, exp, fmu_dir=None):
        self.exp = exp
        self.units = []
        try:
            self.traj = self._unit("Trajectory", fmu_dir)
            self.plant = self._unit("HydraulicPlant", fmu_dir)
            self.ctrl = self._unit(exp.controller_fmu, fmu_dir)
            stop = (exp.n - 1) * exp.Ts
            for u in self.units:
                u.setup(stop)
            self.traj.set_parameters(trajectory_parameters(exp), optional=("u_prbs", "u_prbs_dt"))
            self.plant.set_parameters(plant_parameters(exp))
            self.ctrl.set_parameters(controller_parameters(exp))
            for u in self.units:
                u.initialize()
            self._layout()
        except BaseException:
            self.close()
            raise

    def _unit(self, name, fmu_dir):
        u = FmuUnit(name, fmu_path(name, fmu_dir))
        self.units.append(u)
        return u

    def _layout(self):
        """Columns of the working record: each FMU's outputs contiguous, and the
        controller's inputs contiguous (plant's tail + trajectory's head)."""
        ins, outs = CONTROLLER_IO[self.exp.controller_fmu]
        from_plant = [n for n in ins if n in PLANT_OUTPUTS]
        from_traj = [n for n in ins if n in TRAJ_OUTPUTS]
        assert list(ins) == from_plant + from_traj
        plant_order = [n for n in PLANT_OUTPUTS if n not in from_plant] + from_plant
        traj_order = from_traj + [n for n in TRAJ_OUTPUTS if n not in from_traj]
        work = ["time"] + list(outs) + plant_order + traj_order
        self.work_columns = tuple(work)
        self.c_off = 1
        self.p_off = 1 + len(outs)
        self.t_off = self.p_off + len(plant_order)
        self.in_off = self.p_off + len(plant_order) - len(from_plant)
        self.t_vr = self.traj.vr_array(traj_order, ("output",))
        self.p_vr = self.plant.vr_array(plant_order, ("output",))
        self.ci_vr = self.ctrl.vr_array(ins, ("input",))
        self.co_vr = self.ctrl.vr_array(outs, ("output",))
        self.u_vr = self.plant.vr_array(["u"], ("input",))
        cols = self.exp.columns()
        self.perm = [work.index(c) for c in cols]
        self.columns = cols

    def run(self, timing=False):
        """Step the loop through the experiment; returns a Record.

        With ``timing``, the meta data get the time spent in each FMU's
        calls (doStep plus its set/get), in seconds.
        """
        exp = self.exp
        n, Ts = exp.n, exp.Ts
        ncol = len(self.work_columns)
        work = np.zeros((n, ncol))
        times = [k * Ts for k in range(n)]
        work[:, 0] = times
        t0 = _time.perf_counter()
        if timing:
            spent = self._loop_timed(work, times, Ts)
        else:
            self._loop(work, times, Ts)
            spent = None
        wall = _time.perf_counter() - t0
        data = np.ascontiguousarray(work[:, self.perm])
        meta = dict(exp.describe(), runner="FMUs through fmpy", master=MASTER_SCHEME,
                    wall_time=wall, fmus={u.name: str(u.path) for u in self.units})
        warn = {u.name: u.warnings()[:5] for u in self.units if u.warnings()}
        if warn:
            meta["fmu_warnings"] = warn
        if spent is not None:
            meta["fmu_time"] = spent
        return Record(self.columns, data, meta)

    def _loop(self, work, times, Ts):
        tu, pu, cu = self.traj, self.plant, self.ctrl
        tc, pc, cc = tu.c, pu.c, cu.c
        tget, tstep = tu.get_real, tu.do_step
        pget, pset, pstep = pu.get_real, pu.set_real, pu.do_step
        cset, cstep, cget = cu.set_real, cu.do_step, cu.get_real
        t_vr, t_n = self.t_vr
        p_vr, p_n = self.p_vr
        ci_vr, ci_n = self.ci_vr
        co_vr, co_n = self.co_vr
        u_vr, _ = self.u_vr
        stride = work.shape[1] * 8
        base = work.ctypes.data
        o_t, o_p, o_in, o_c = 8 * self.t_off, 8 * self.p_off, 8 * self.in_off, 8 * self.c_off
        last = len(times) - 1
        for k, t in enumerate(times):
            row = base + k * stride
            s = tget(tc, t_vr, t_n, row + o_t)
            if s:
                tu.fail(s, "fmi2GetReal", t)
            s = pget(pc, p_vr, p_n, row + o_p)
            if s:
                pu.fail(s, "fmi2GetReal", t)
            s = cset(cc, ci_vr, ci_n, row + o_in)
            if s:
                cu.fail(s, "fmi2SetReal", t)
            s = cstep(cc, t, Ts, 1)
            if s:
                cu.fail(s, "fmi2DoStep", t)
            s = cget(cc, co_vr, co_n, row + o_c)
            if s:
                cu.fail(s, "fmi2GetReal", t)
            if k == last:
                break
            s = pset(pc, u_vr, 1, row + o_c)
            if s:
                pu.fail(s, "fmi2SetReal", t)
            s = pstep(pc, t, Ts, 1)
            if s:
                pu.fail(s, "fmi2DoStep", t)
            s = tstep(tc, t, Ts, 1)
            if s:
                tu.fail(s, "fmi2DoStep", t)

    def _loop_timed(self, work, times, Ts):
        """As _loop, timing each FMU's share (doStep + the set/get calls addressed
        to it) per step: returns {name: array of ns per step}."""
        clock = _time.perf_counter_ns
        tu, pu, cu = self.traj, self.plant, self.ctrl
        tc, pc, cc = tu.c, pu.c, cu.c
        t_vr, t_n = self.t_vr
        p_vr, p_n = self.p_vr
        ci_vr, ci_n = self.ci_vr
        co_vr, co_n = self.co_vr
        u_vr, _ = self.u_vr
        stride = work.shape[1] * 8
        base = work.ctypes.data
        o_t, o_p, o_in, o_c = 8 * self.t_off, 8 * self.p_off, 8 * self.in_off, 8 * self.c_off
        last = len(times) - 1
        ns = [[0, 0, 0] for _ in times]
        for k, t in enumerate(times):
            row = base + k * stride
            acc = ns[k]
            a = clock()
            s = tu.get_real(tc, t_vr, t_n, row + o_t)
            b = clock()
            if s:
                tu.fail(s, "fmi2GetReal", t)
            s = pu.get_real(pc, p_vr, p_n, row + o_p)
            c = clock()
            if s:
                pu.fail(s, "fmi2GetReal", t)
            s1 = cu.set_real(cc, ci_vr, ci_n, row + o_in)
            s2 = cu.do_step(cc, t, Ts, 1) if s1 < 2 else 0
            s3 = cu.get_real(cc, co_vr, co_n, row + o_c) if max(s1, s2) < 2 else 0
            d = clock()
            if s1 or s2 or s3:
                cu.fail(max(s1, s2, s3), "controller set/doStep/get", t)
            acc[0] = b - a
            acc[1] = c - b
            acc[2] = d - c
            if k == last:
                break
            a = clock()
            s1 = pu.set_real(pc, u_vr, 1, row + o_c)
            s2 = pu.do_step(pc, t, Ts, 1) if s1 < 2 else 0
            b = clock()
            if s1 or s2:
                pu.fail(max(s1, s2), "plant set/doStep", t)
            s = tu.do_step(tc, t, Ts, 1)
            c = clock()
            if s:
                tu.fail(s, "fmi2DoStep", t)
            acc[1] += b - a
            acc[0] += c - b
        arr = np.array(ns[:last], dtype=float)  # full steps only
        return {tu.name: arr[:, 0], pu.name: arr[:, 1], cu.name: arr[:, 2]}

    def close(self):
        for u in reversed(self.units):
            try:
                u.close()
            except Exception:  # pragma: no cover - teardown must not mask the cause
                pass
        self.units = []


def run_fmus(scenario, rig=None, controller=None, friction=None, duration=None,
             fmu_dir=None, timing=False):
    """Run an experiment through the FMUs; returns a Record (see module docstring)."""
    exp = scenario if isinstance(scenario, Experiment) else experiment(
        scenario, rig, controller, friction, duration)
    loop = FmuLoop(exp, fmu_dir)
    try:
        return loop.run(timing=timing)
    finally:
        loop.close()


def compare(a, b, columns=None):
    """{column: max relative difference} of two records over their common columns,
    relative to each column's largest magnitude (0 where both are zero)."""
    cols = columns or [c for c in a.columns if c in b.columns]
    out = {}
    for c in cols:
        x, y = a[c], b[c]
        scale = max(float(np.max(np.abs(x))), float(np.max(np.abs(y))))
        d = float(np.max(np.abs(x - y)))
        out[c] = d / scale if scale > 0 else d
    return out


def tracking_errors(record):
    """(max |e|, rms e) of the tracking error: x - x_ref, or F - F_ref for force tracking."""
    force = record.meta.get("controller") == "force"
    e = record["F"] - record["F_ref"] if force else record["x"] - record["x_ref"]
    return float(np.max(np.abs(e))), float(math.sqrt(np.mean(e * e))), ("N" if force else "m")


# --- building ----------------------------------------------------------------------

def _sources():
    src = ROOT / "fmu_src"
    files = list(src.glob("*.py")) + list((src / "hydroservo").glob("*.py")) \
        + list((src / "hydroservo").glob("*.toml"))
    builder = ROOT / "build_fmus.py"
    if builder.is_file():
        files.append(builder)
    return files


def _import_builder():
    import importlib.util
    path = ROOT / "build_fmus.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("build_fmus", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _built_digest(fmu):
    import zipfile
    try:
        with zipfile.ZipFile(fmu) as z:
            return z.read("resources/BUILD_DIGEST.txt").decode().strip()
    except (KeyError, OSError, zipfile.BadZipFile):
        return None


def stale_fmus(fmu_dir=None, names=FMU_NAMES, builder=None):
    """Names of the FMUs that are missing or out of date with their sources:
    by build_fmus.py's source digest when it is there, else by file times."""
    d = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    digest = getattr(builder, "source_digest", None)
    is_fresh = getattr(builder, "is_fresh", None)
    newest = None
    out = []
    for name in names:
        p = d / f"{name}.fmu"
        if not p.is_file():
            out.append(name)
        elif is_fresh is not None:
            if not is_fresh(name, d):
                out.append(name)
        elif digest is not None:
            if _built_digest(p) != digest(name):
                out.append(name)
        else:
            if newest is None:
                newest = max((f.stat().st_mtime for f in _sources()), default=0.0)
            if p.stat().st_mtime < newest:
                out.append(name)
    return out


def ensure_fmus(fmu_dir=None, names=FMU_NAMES, log=print):
    """The FMU directory, after building (build_fmus.py at the repository root)
    the FMUs that are missing or stale there.

    Only the default build directory is (re)built; an explicitly given
    directory is used as it is (it must hold the FMUs).
    """
    d = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    if fmu_dir is not None and d.resolve() != DEFAULT_FMU_DIR.resolve():
        missing = [n for n in names if not (d / f"{n}.fmu").is_file()]
        if missing:
            raise BenchError(f"{d}: no {', '.join(m + '.fmu' for m in missing)}")
        return d
    builder = _import_builder()
    stale = stale_fmus(d, names, builder)
    if not stale:
        return d
    if builder is None or not callable(getattr(builder, "build", None)):
        raise BenchError(f"{d}: FMU(s) {', '.join(stale)} missing or out of date; "
                         f"build them with `python build_fmus.py`")
    log(f"building FMU(s) {', '.join(stale)} (missing or out of date) ...")
    try:
        problems = builder.build(stale, d, quiet=True)
    except BenchError:
        raise
    except (Exception, SystemExit) as exc:
        raise BenchError(f"building the FMUs failed ({exc}); run `python build_fmus.py` "
                         f"to see why") from None
    for model, probs in (problems or {}).items():
        if probs:
            log(f"warning: {model}.fmu has {len(probs)} validation problem(s); "
                f"see `python build_fmus.py {model}`")
    still = [n for n in names if not (d / f"{n}.fmu").is_file()]
    if still:
        raise BenchError(f"{d}: {', '.join(still)} still missing after the build; "
                         f"run `python build_fmus.py`")
    return d
