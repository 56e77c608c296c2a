"""One FMI 2.0 co-simulation FMU instance through fmpy: the adapter the loops use.

:func:`load_fmu` extracts an FMU once per process; :class:`FmuUnit`
instantiates it with a logger that files every message under its instance,
keeps its value references and the raw ``fmi2GetReal``/``fmi2SetReal``/
``fmi2DoStep`` entry points (plain addresses, no per-call conversion), sets
parameters by name (Real or Integer as the FMU declares) and turns every
FMI status above warning into a :class:`hydroservo.errors.BenchError` (a
:class:`ParameterError` when the FMU rejected a parameter) that carries the
message the FMU logged.  :meth:`FmuUnit.check_contract` checks a plug-in
FMU against the variable contract of docs/INTERFACES.md.
"""
import ast
import atexit
import ctypes
import re
import shutil
from pathlib import Path

from hydroservo import errors as _errors
from hydroservo.errors import BenchError, ParameterError

from bench.fmi.freshness import DEFAULT_FMU_DIR

__all__ = ["FmuDescription", "FmuUnit", "load_fmu", "fmu_path", "STATUS_NAMES"]


_EXTRACTED = {}  # (path, mtime_ns, size) -> (unzipdir, model description)


def _cleanup():
    for unzipdir, _ in _EXTRACTED.values():
        shutil.rmtree(unzipdir, ignore_errors=True)
    _EXTRACTED.clear()


atexit.register(_cleanup)


def fmu_path(name: str, fmu_dir=None) -> Path:
    """The bench's FMU ``name`` in ``fmu_dir``; a BenchError when it is not there.

    Parameters
    ----------
    name : str
        Model name (``Trajectory``, ``HydraulicPlant`` ...).
    fmu_dir : path, optional
        Directory of the FMUs (default build/fmus).
    """
    d = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    p = d / f"{name}.fmu"
    if not p.is_file():
        raise BenchError(f"{p}: FMU not found (build the FMUs with `python build_fmus.py`)")
    return p


def load_fmu(path) -> tuple:
    """(unzipdir, model description) of an FMU, extracted once per process.

    Parameters
    ----------
    path : path
        The .fmu file.
    """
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


STATUS_NAMES = {0: "OK", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}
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


class FmuDescription:
    """An FMU's model description with the contract's names: variables by
    contract name (after ``rename``), causality and unit checks.

    Parameters
    ----------
    name : str
        The model's name in the bench (``Trajectory``, ``HydraulicPlant`` ...).
    path : path
        The .fmu file.
    rename : dict, optional
        ``{contract name: the FMU's variable name}`` (``--map OURS=THEIRS``).
    plug_in : str or bool
        A user's FMU: its role (``"controller"``, ``"plant"``); messages then
        name the variable contract.
    """

    def __init__(self, name: str, path, rename=None, plug_in=False):
        self.name = name
        self.path = Path(path)
        self.rename = dict(rename or {})
        self.plug_in = plug_in
        self.md = load_fmu(path)[1]
        self.variables = {v.name: v for v in self.md.modelVariables}

    @property
    def label(self) -> str:
        """How messages name the FMU."""
        if self.plug_in:
            role = self.plug_in if isinstance(self.plug_in, str) else "plug-in"
            return f"{role} FMU {self.md.coSimulation.modelIdentifier}"
        return f"FMU {self.name}"

    def var(self, name: str, causality=None):
        """The model variable of contract name ``name`` (after the ``rename`` map).

        Parameters
        ----------
        name : str
            The variable's name in the contract (docs/INTERFACES.md).
        causality : tuple of str, optional
            Accepted causalities; another one raises a BenchError.
        """
        theirs = self.rename.get(name, name)
        v = self.variables.get(theirs)
        mapped = f" (mapped from '{name}')" if theirs != name else ""
        if v is None:
            hint = (f"; map another variable with --map {name}=THEIRS" if self.plug_in
                    else " (docs/INTERFACES.md names it)")
            raise BenchError(f"{self.path}: {self.label} has no variable '{theirs}'{mapped}"
                             f"{hint}")
        if causality is not None and v.causality not in causality:
            raise BenchError(f"{self.path}: variable '{theirs}'{mapped} of the {self.label} is "
                             f"{v.causality}, expected {'/'.join(causality)}")
        return v

    def has(self, name: str, causality=None) -> bool:
        """True when the FMU has the contract variable ``name`` (of that causality).

        Parameters
        ----------
        name : str
            Contract name.
        causality : tuple of str, optional
            Accepted causalities.
        """
        v = self.variables.get(self.rename.get(name, name))
        return v is not None and (causality is None or v.causality in causality)

    def check_units(self, expected: dict) -> None:
        """Raise a BenchError when a variable's declared unit differs from the contract's.

        Parameters
        ----------
        expected : dict
            ``{contract name: unit}``; variables without a declared unit pass.
        """
        for name, unit in expected.items():
            if not self.has(name):
                continue
            v = self.var(name)
            declared = v.unit or (v.declaredType.unit if getattr(v, "declaredType", None) else None)
            if declared and declared != unit and not (unit == "1" and declared in ("", "1")):
                theirs = self.rename.get(name, name)
                mapped = f" (mapped from '{name}')" if theirs != name else ""
                raise BenchError(f"{self.path}: variable '{theirs}'{mapped} of the {self.label} "
                                 f"has unit '{declared}', the contract wants '{unit}' for "
                                 f"'{name}' (docs/INTERFACES.md)")


class FmuUnit(FmuDescription):
    """One instantiated FMU with its value references and raw FMI entry points."""

    def __init__(self, name: str, path, instance_name=None, logging_on: bool = True,
                 rename=None, plug_in=False):
        """Instantiate the FMU ``path`` as model ``name``.

        Parameters
        ----------
        name : str
            The model's name in the bench (``Trajectory``, ``HydraulicPlant`` ...).
        path : path
            The .fmu file.
        instance_name : str, optional
            FMI instance name (default ``name``).
        logging_on : bool
            fmi2Instantiate's loggingOn.
        rename : dict, optional
            ``{contract name: the FMU's variable name}`` (``--map OURS=THEIRS``).
        plug_in : str or bool
            A user's FMU: its role (messages name the variable contract).
        """
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
        )
        from fmpy.logging import addLoggerProxy

        super().__init__(name, path, rename, plug_in)
        unzipdir, md = load_fmu(path)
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
    def vr_array(self, names, causality=None) -> tuple:
        """(ctypes array of value references, count) of contract names.

        Parameters
        ----------
        names : sequence of str
            Contract names (after the ``rename`` map).
        causality : tuple of str, optional
            Accepted causalities.
        """
        vrs = [self.var(n, causality).valueReference for n in names]
        arr = (ctypes.c_uint * len(vrs))(*vrs)
        return arr, len(vrs)

    def set_parameters(self, values: dict, optional=()) -> None:
        """Set parameter values by name (Real or Integer as the FMU declares).

        Parameters
        ----------
        values : dict
            ``{contract name: value}``.
        optional : dict or sequence, optional
            Names the FMU may lack while the value is their default
            (``{name: default}``; a plain sequence means default 0): features
            an older FMU does not have and the experiment does not use.
        """
        defaults = optional if isinstance(optional, dict) else dict.fromkeys(optional, 0.0)
        reals, ints = [], []
        for name, val in values.items():
            if name in defaults and not self.has(name) and val == defaults[name]:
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

    def setup(self, stop_time) -> None:
        """fmi2SetupExperiment (start 0, the experiment's stop time).

        Parameters
        ----------
        stop_time : float
            The experiment's stop time, s.
        """
        try:
            self.fmu.setupExperiment(startTime=0.0, stopTime=stop_time)
        except Exception as exc:
            raise self._error("fmi2SetupExperiment", getattr(exc, "status", 3)) from None
        self.set_up = True

    def initialize(self, Ts=None, stop_time=None) -> None:
        """Enter and exit initialization mode (the FMU applies its parameters),
        after fmi2SetupExperiment(0, stop_time) if :meth:`setup` was not called.

        Parameters
        ----------
        Ts : float, optional
            Unused (the FMUs take the step from doStep).
        stop_time : float, optional
            Stop time for fmi2SetupExperiment when :meth:`setup` was not called.
        """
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
    def fail(self, status: int, what: str, t=None) -> None:
        """Status of a raw call: warnings are kept, anything worse raises.

        Parameters
        ----------
        status : int
            The FMI status.
        what : str
            The call, for the message.
        t : float, optional
            The time of the call, s.
        """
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
        return cls(f"FMU {self.name} ({STATUS_NAMES.get(status, status)} in {what}): {msg}")

    def warnings(self) -> list:
        """The warning messages the FMU logged."""
        return [m for s, _, m in self.log if s == 1]

    # -- teardown
    def close(self) -> None:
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


