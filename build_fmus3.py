#!/usr/bin/env python3
"""Build the bench's FMI 3.0 plant FMUs (pythonfmu3) into build/fmus/.

    python build_fmus3.py [--out DIR] [--if-stale] [MODEL ...]

Models (``fmu_src/fmi3/<Model>.py``, thin wrappers over hydroservo; the
shared machinery is ``fmu_src/fmi3/hydroservo_fmi3.py``):

- ``HydraulicPlant3``: co-simulation, the FMI 2.0 HydraulicPlant's physics;
- ``HydraulicPlantME``: Model Exchange, continuous states x, v, p1, p2,
  derivatives from hydroservo.plant.rhs, event indicators for the valve's
  sign, stick/slip and the end stops.

``build_fmus.py`` without model arguments calls this too, after the FMI 2.0
FMUs (with ``--if-stale`` only when it had an FMI 2.0 FMU to rebuild; this
script's own ``--if-stale`` always checks).  Steps per FMU:

1. ``pythonfmu3.FmuBuilder.build_FMU`` with the hydroservo package and
   hydroservo_fmi3.py as project files, needsExecutionTool=false,
   canGetAndSetFMUState=true, canSerializeFMUState=true (and
   canHandleVariableCommunicationStepSize / needsCompletedIntegratorStep=false);
2. a rewrite of modelDescription.xml: UnitDefinitions for every unit used
   (SI base-unit exponents from build_fmus.base_exponents), descriptions
   checked;
3. the status shim (x86_64-linux), generated from pythonfmu3's own
   fmi3FunctionTypes.h: pythonfmu3 0.3.4's library is renamed
   ``pythonfmu3-export.so`` and a small C library in front of it forwards
   every FMI 3 function, and

   - returns the worst status logged during the call (the Python code logs
     bad parameters and inputs with status error and never raises; stock
     pythonfmu3 returns fmi3OK for them),
   - fixes ``fmi3Terminate``, which in pythonfmu3 0.3.4 returns fmi3Fatal
     after a *successful* terminate (``component->slave->Terminate();
     return fmi3Fatal;`` in cppfmu/fmi_functions.cpp): it returns fmi3OK,
   - sets the output arguments of ``fmi3DoStep`` that pythonfmu3 leaves
     unwritten (eventHandlingNeeded, earlyReturn = false; lastSuccessfulTime
     = t + h),
   - refuses fmi3InstantiateScheduledExecution (pythonfmu3 throws a C++
     exception out of an extern "C" function there),
   - fixes a use-after-free at process exit: pythonfmu3 resets its static
     ``std::shared_ptr<PyState>`` from a library destructor that runs after
     the shared_ptr's own destructor (exit handlers run first), which
     corrupted the heap ("corrupted double-linked list") after any run that
     loaded the FMU; the shim registers an exit handler, after loading the
     library, that resets the pointer while it is alive;

   errors and warnings always reach the host's logger, other messages only
   with logging on.  The inner library gets its own instance environment.
4. ``fmpy.validation.validate_fmu``: any problem makes the build fail.

Not fixed here, documented (docs/TOOLS.md): pythonfmu3 0.3.4 ignores the
start/stop time of fmi3EnterInitializationMode (the bench starts at 0), and
its fmi3CompletedIntegratorStep never calls Python (the ME plant needs no
step events: needsCompletedIntegratorStep=false).
"""
import argparse
import io
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from build_fmus import built_digest, digest_files, package_files, run_child, unit_definitions

ROOT = Path(__file__).resolve().parent
SRC = ROOT / "fmu_src" / "fmi3"
PACKAGE = ROOT / "fmu_src" / "hydroservo"
SUPPORT = SRC / "hydroservo_fmi3.py"
DEFAULT_OUT = ROOT / "build" / "fmus"
MODELS = ("HydraulicPlant3", "HydraulicPlantME")
REAL_LIB = "pythonfmu3-export.so"
PLATFORM = "x86_64-linux"

COMMON_OPTIONS = dict(needsExecutionTool=False, canGetAndSetFMUState=True,
                      canSerializeFMUState=True)
OPTIONS = {"HydraulicPlant3": dict(COMMON_OPTIONS, canHandleVariableCommunicationStepSize=True),
           "HydraulicPlantME": dict(COMMON_OPTIONS, needsCompletedIntegratorStep=False)}


# --- modelDescription rewrite --------------------------------------------------------
def rewrite_model_description(xml_bytes, model):
    """The fixed modelDescription.xml (bytes) and notes of what was changed."""
    root = ET.fromstring(xml_bytes)
    notes = []
    for tag in ("CoSimulation", "ModelExchange"):
        node = root.find(tag)
        if node is None:
            continue
        for k, v in OPTIONS[model].items():
            if node.get(k) != str(v).lower():
                node.set(k, str(v).lower())
                notes.append(f"{tag} {k}={str(v).lower()}")
    variables = root.find("ModelVariables")
    units = []
    for sv in variables:
        if not sv.get("description"):
            raise ValueError(f"{model}: variable {sv.get('name')} has no description")
        if sv.tag == "Float64":
            unit = sv.get("unit")
            if not unit:
                raise ValueError(f"{model}: Float64 variable {sv.get('name')} has no unit")
            if unit not in units:
                units.append(unit)
    ud = unit_definitions(root, units)
    # schema order: ModelExchange/CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories ...
    last = max(list(root).index(n) for n in root if n.tag in ("ModelExchange", "CoSimulation"))
    root.insert(last + 1, ud)
    ET.indent(root, space="  ")
    text = b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")
    return text + b"\n", notes


# --- status shim (generated from pythonfmu3's fmi3FunctionTypes.h) ------------------------
SPECIAL = {"fmi3GetVersion", "fmi3InstantiateModelExchange", "fmi3InstantiateCoSimulation",
           "fmi3InstantiateScheduledExecution", "fmi3FreeInstance", "fmi3Terminate",
           "fmi3DoStep", "fmi3SetDebugLogging"}

SHIM_HEAD = r"""
/* Status shim in front of pythonfmu3 0.3.4's FMI 3.0 library (generated by
 * build_fmus3.py from pythonfmu3's fmi3FunctionTypes.h; see its docstring). */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"

typedef struct {
    fmi3Instance inner;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
    fmi3Status worst;
    int logging;
} Shim;

static void *lib;
static char lib_error[1024];
static void (*fin)(void);

static void release_py_state(void) { if (fin) fin(); }

static void *real(const char *name) {
    Dl_info info;
    char path[4096];
    if (!lib) {
        if (!dladdr((void *)&real, &info) || !info.dli_fname) {
            snprintf(lib_error, sizeof lib_error, "status shim: cannot locate itself");
            return NULL;
        }
        snprintf(path, sizeof path, "%s", info.dli_fname);
        char *slash = strrchr(path, '/');
        if (slash) slash[1] = '\0'; else path[0] = '\0';
        strncat(path, "__REAL_LIB__", sizeof path - strlen(path) - 1);
        /* never dlclose'd (as the FMI 2 shim: C++ static destructors) */
        lib = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
        if (!lib) {
            snprintf(lib_error, sizeof lib_error, "status shim: cannot load %s: %s", path, dlerror());
            return NULL;
        }
        /* pythonfmu3's library keeps a static std::shared_ptr<PyState> and
           resets it from an __attribute__((destructor)) function: at process
           exit the shared_ptr's own destructor (an exit handler) has run
           before, and the reset then releases the freed control block again
           (heap corruption, "corrupted double-linked list" at exit).  An exit
           handler registered now runs before the shared_ptr's destructor and
           resets it while it is alive; the later reset finds it empty. */
        fin = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
        if (fin) atexit(release_py_state);
    }
    return dlsym(lib, name);
}

static void shim_logger(fmi3InstanceEnvironment env, fmi3Status st, fmi3String cat, fmi3String msg) {
    Shim *s = (Shim *)env;
    if ((st == fmi3Warning || st >= fmi3Error) && st > s->worst) s->worst = st;
    if (!s->logger) return;
    if (st >= fmi3Warning && st != fmi3Discard) { s->logger(s->env, st, cat, msg); return; }
    if (s->logging) s->logger(s->env, st, cat, msg);
}

static fmi3Status merge(Shim *s, fmi3Status r) { return s->worst > r ? s->worst : r; }

static void fail_load(fmi3InstanceEnvironment env, fmi3LogMessageCallback cb) {
    if (cb) cb(env, fmi3Fatal, "logStatusFatal", lib_error[0] ? lib_error : "status shim: symbol missing");
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String token,
    fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
    fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    fmi3InstantiateModelExchangeTYPE *f = (fmi3InstantiateModelExchangeTYPE *)real("fmi3InstantiateModelExchange");
    if (!f) { fail_load(env, logMessage); return NULL; }
    Shim *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->env = env; s->logger = logMessage; s->logging = loggingOn;
    s->inner = f(instanceName, token, resourcePath, visible, fmi3True, s, shim_logger);
    if (!s->inner) { free(s); return NULL; }
    return s;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String token,
    fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
    fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference requiredIntermediateVariables[], size_t nRequired,
    fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
    fmi3IntermediateUpdateCallback intermediateUpdate) {
    fmi3InstantiateCoSimulationTYPE *f = (fmi3InstantiateCoSimulationTYPE *)real("fmi3InstantiateCoSimulation");
    if (!f) { fail_load(env, logMessage); return NULL; }
    Shim *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->env = env; s->logger = logMessage; s->logging = loggingOn;
    s->inner = f(instanceName, token, resourcePath, visible, fmi3True, eventModeUsed,
                 earlyReturnAllowed, requiredIntermediateVariables, nRequired, s, shim_logger,
                 intermediateUpdate);
    if (!s->inner) { free(s); return NULL; }
    return s;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String token,
    fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
    fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
    fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lock,
    fmi3UnlockPreemptionCallback unlock) {
    (void)instanceName; (void)token; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lock; (void)unlock;
    if (logMessage) logMessage(env, fmi3Error, "logStatusError",
                               "scheduled execution is not supported (co-simulation or model exchange only)");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Shim *s = (Shim *)instance;
    if (!s) return;
    fmi3FreeInstanceTYPE *f = (fmi3FreeInstanceTYPE *)real("fmi3FreeInstance");
    if (f) f(s->inner);
    free(s);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    Shim *s = (Shim *)instance;
    (void)nCategories; (void)categories;
    s->logging = loggingOn;  /* the inner library always logs; the shim filters */
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Shim *s = (Shim *)instance;
    fmi3TerminateTYPE *f = (fmi3TerminateTYPE *)real("fmi3Terminate");
    if (!f) return fmi3Error;
    s->worst = fmi3OK;
    fmi3Status r = f(s->inner);
    /* pythonfmu3 0.3.4 returns fmi3Fatal after a successful Terminate (and
       fmi3Error when Python's terminate raised) */
    if (r == fmi3Fatal) r = fmi3OK;
    return merge(s, r);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    Shim *s = (Shim *)instance;
    fmi3DoStepTYPE *f = (fmi3DoStepTYPE *)real("fmi3DoStep");
    if (!f) return fmi3Error;
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = t + h;
    s->worst = fmi3OK;
    return merge(s, f(s->inner, t, h, noSetFMUStatePriorToCurrentPoint, eventHandlingNeeded,
                      terminateSimulation, earlyReturn, lastSuccessfulTime));
}
"""

_TYPEDEF = re.compile(r"typedef\s+([\w\s\*]+?)\s*(fmi3\w+?)TYPE\s*\(([^;]*?)\)\s*;", re.S)


def shim_source(header_text):
    """C source of the FMI 3 status shim: the fixed functions above plus a
    generic forwarder for every other function of the header."""
    text = re.sub(r"/\*.*?\*/", "", header_text, flags=re.S)
    out = [SHIM_HEAD.replace("__REAL_LIB__", REAL_LIB)]
    seen = set()
    for ret, name, params in _TYPEDEF.findall(text):
        ret = " ".join(ret.split())
        if name in SPECIAL or name in seen:
            seen.add(name)
            continue
        seen.add(name)
        plist = [" ".join(p.split()) for p in params.split(",")]
        if ret != "fmi3Status" or not plist or not plist[0].startswith("fmi3Instance "):
            raise ValueError(f"shim: unexpected signature {ret} {name}({params})")
        names = []
        for p in plist:
            m = re.search(r"(\w+)\s*(\[\s*\])?$", p)
            names.append(m.group(1))
        args = ", ".join(["s->inner"] + names[1:])
        out.append(
            f"fmi3Status {name}({', '.join(plist)}) {{\n"
            f"    Shim *s = (Shim *)instance;\n"
            f"    {name}TYPE *f = ({name}TYPE *)real(\"{name}\");\n"
            f"    if (!f) return fmi3Error;\n"
            f"    s->worst = fmi3OK;\n"
            f"    return merge(s, f({args}));\n}}\n")
    missing = SPECIAL - seen
    if missing:
        raise ValueError(f"shim: header lacks {sorted(missing)}")
    return "\n".join(out), sorted(seen)


def pythonfmu3_dir():
    import pythonfmu3
    return Path(pythonfmu3.__file__).parent


def build_shim(workdir):
    """Compile the FMI 3 status shim (x86_64-linux) into workdir; returns its path."""
    inc = pythonfmu3_dir() / "pythonfmu-export" / "src" / "fmi"
    src = Path(workdir) / "status_shim3.c"
    out = Path(workdir) / "status_shim3.so"
    code, _ = shim_source((inc / "fmi3FunctionTypes.h").read_text())
    src.write_text(code)
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("build_fmus3: a C compiler (cc) is needed for the status shim")
    subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Werror", "-fPIC", "-shared",
                    "-fvisibility=default", "-I", str(inc), "-o", str(out), str(src), "-ldl"],
                   check=True)
    return out


def postprocess(fmu, shim, model):
    """Rewrite modelDescription.xml and install the shim (in place)."""
    buf = io.BytesIO()
    notes = []
    so = f"binaries/{PLATFORM}/{model}.so"
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zout:
        names = zin.namelist()
        if so not in names:
            raise RuntimeError(f"{fmu}: no {so} (pythonfmu3 layout changed?)")
        for name in names:
            data = zin.read(name)
            if name == "modelDescription.xml":
                data, notes = rewrite_model_description(data, model)
            elif name == so:
                zout.writestr(f"binaries/{PLATFORM}/{REAL_LIB}", data)
                data = shim.read_bytes()
            zout.writestr(name, data)
    fmu.write_bytes(buf.getvalue())
    return notes


# --- freshness ------------------------------------------------------------------------
def source_digest(model):
    """Digest of the script, its support module, the package, this file and pythonfmu3's version."""
    try:
        extra = (pythonfmu3_version(),)
    except ImportError:
        extra = ()
    return digest_files([SRC / f"{model}.py", SUPPORT, Path(__file__).resolve()] + package_files(), extra)


def pythonfmu3_version():
    from importlib.metadata import version
    return version("pythonfmu3")


def is_fresh(model, out=DEFAULT_OUT):
    return built_digest(Path(out) / f"{model}.fmu") == source_digest(model)


# --- building -----------------------------------------------------------------------------
def build(models=MODELS, out=DEFAULT_OUT, quiet=False, if_stale=False):
    """Build in a child process (pythonfmu3's builder imports the scripts by
    module name); returns {model: [problems]}."""
    return run_child(Path(__file__).resolve(), out, models, quiet,
                     ["--if-stale"] if if_stale else [])


def _build_here(models, out, quiet=False):
    from fmpy.validation import validate_fmu
    from pythonfmu3 import FmuBuilder

    import hydroservo  # noqa: F401  the installed copy (numba cache) if the scripts import it

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    with tempfile.TemporaryDirectory(prefix="build_fmus3_") as tmp:
        shim = build_shim(tmp)
        for model in models:
            t0 = time.perf_counter()
            stage = Path(tmp) / model
            stage.mkdir()
            pkg = stage / "hydroservo"
            shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            support = stage / SUPPORT.name
            shutil.copy2(SUPPORT, support)
            script = stage / f"{model}.py"
            shutil.copy2(SRC / f"{model}.py", script)
            built = FmuBuilder.build_FMU(script, dest=stage, project_files=[pkg, support],
                                         **OPTIONS[model])
            built = Path(built)
            notes = postprocess(built, shim, model)
            with zipfile.ZipFile(built, "a") as z:
                z.writestr("resources/BUILD_DIGEST.txt", source_digest(model))
            dest = out / f"{model}.fmu"
            shutil.move(str(built), dest)
            problems = validate_fmu(str(dest))
            results[model] = problems
            if not quiet:
                status = "ok" if not problems else f"{len(problems)} PROBLEM(S)"
                rel = dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest
                print(f"{rel}: {status} ({time.perf_counter() - t0:.2f} s)"
                      + (f"; fixed: {', '.join(notes)}" if notes else ""))
                for p in problems:
                    print(f"    {p}")
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", help=f"models to build (default: {' '.join(MODELS)})")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default build/fmus)")
    ap.add_argument("--if-stale", action="store_true",
                    help="build only FMUs whose recorded source digest differs from the sources")
    ap.add_argument("-q", "--quiet", action="store_true")
    ap.add_argument("--json", action="store_true",
                    help="print {model: [problems]} as JSON on the last line (for build())")
    args = ap.parse_args(argv)
    models = args.models or list(MODELS)
    for m in models:
        if not (SRC / f"{m}.py").exists():
            ap.error(f"no FMU script fmu_src/fmi3/{m}.py")
    try:
        import pythonfmu3  # noqa: F401
    except ImportError:
        # optional (the `tools` extra): skipped with a note unless asked for by name
        print("build_fmus3: pythonfmu3 is not installed (pip install '.[tools]'); "
              "the FMI 3.0 FMUs are not built", file=sys.stderr)
        if args.json:
            print(json.dumps({m: ["pythonfmu3 not installed"] for m in args.models}))
        return 1 if args.models else 0
    if args.if_stale:
        fresh = [m for m in models if is_fresh(m, args.out)]
        models = [m for m in models if m not in fresh]
        if fresh and not args.quiet:
            print(f"up to date: {', '.join(fresh)}")
    results = _build_here(models, args.out, args.quiet) if models else {}
    if args.json:
        print(json.dumps(results))
    bad = {m: p for m, p in results.items() if p}
    if bad:
        print(f"build_fmus3: validation problems in {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
