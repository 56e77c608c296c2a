#!/usr/bin/env python3
"""Build the bench's FMI 2.0 co-simulation FMUs into build/fmus/.

    python build_fmus.py [--out DIR] [--if-stale] [MODEL ...]

``--if-stale`` rebuilds only FMUs whose recorded source digest
(``resources/BUILD_DIGEST.txt``: the script, the hydroservo package and this
file) differs from the sources; ``is_fresh(model)`` is the same check for
other code.  (A process that already ran an FMU keeps running the code it
loaded first, whatever is rebuilt: pythonfmu finds classes by module name.)

Steps, per FMU (``fmu_src/<Model>.py``, a pythonfmu Fmi2Slave whose module
name is the model name):

1. ``pythonfmu.FmuBuilder.build_FMU`` with the ``hydroservo`` package as a
   project file (the FMU is self-contained) and the options
   needsExecutionTool=false, canHandleVariableCommunicationStepSize=true,
   canGetAndSetFMUstate=true, canSerializeFMUstate=true;
2. a rewrite of modelDescription.xml: UnitDefinitions for every unit used
   (with SI base-unit exponents where they are integers), ModelStructure
   Outputs with ``dependencies=""`` (no direct feedthrough: outputs change
   in doStep only) and InitialUnknowns for outputs that are not
   initial="exact", Integer variables never continuous;
3. the status shim (linux64): pythonfmu 0.7.0 can only report fmi2OK,
   fmi2Discard (do_step returned False) or fmi2Fatal (any Python exception,
   after which the component is unusable).  The FMUs never raise; they log
   bad parameters and inputs with status error.  A small C library,
   compiled here and installed as ``binaries/linux64/<Model>.so`` in front
   of pythonfmu's (renamed ``pythonfmu-export.so``), makes every FMI call
   return the worst status logged during the call (so fmi2Error with the
   message), always forwards error and fatal messages to the host's logger
   and everything else only with logging on (and the categories of
   fmi2SetDebugLogging).  The win64 binary is pythonfmu's, unchanged;
4. ``fmpy.validation.validate_fmu``: any problem makes the script exit 1.
"""
import argparse
import hashlib
import io
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

ROOT = Path(__file__).resolve().parent
SRC = ROOT / "fmu_src"
PACKAGE = SRC / "hydroservo"
DEFAULT_OUT = ROOT / "build" / "fmus"
MODELS = ("HydraulicPlant", "NonlinearController", "LinearController", "Trajectory")
OPTIONAL_MODELS = ("HydraulicRig",)
REAL_LIB = "pythonfmu-export.so"

FMU_OPTIONS = dict(needsExecutionTool=False, canHandleVariableCommunicationStepSize=True,
                   canGetAndSetFMUstate=True, canSerializeFMUstate=True)

# --- units ------------------------------------------------------------------------
#: SI base-unit exponents (kg, m, s) of the unit symbols the bench uses.
_BASE = {"m": (0, 1, 0), "s": (0, 0, 1), "kg": (1, 0, 0), "N": (1, 1, -2),
         "Pa": (1, -1, -2), "Hz": (0, 0, -1), "1": (0, 0, 0)}
_TOKEN = re.compile(r"^(kg|Pa|Hz|m|s|N|1)(-?\d+(?:\.\d+)?)?$")


def base_exponents(unit):
    """(kg, m, s) exponents of a unit like 'm3/(s.Pa0.5)', or None if not integer."""
    num, _, den = unit.partition("/")
    exps = [0.0, 0.0, 0.0]
    for part, sign in ((num, 1), (den, -1)):
        part = part.strip().strip("()")
        if not part:
            continue
        for tok in re.split(r"\.(?=[A-Za-z])", part):
            m = _TOKEN.match(tok)
            if not m:
                raise ValueError(f"unit {unit!r}: unknown symbol {tok!r}")
            power = float(m.group(2) or 1)
            for i, e in enumerate(_BASE[m.group(1)]):
                exps[i] += sign * power * e
    if any(e != int(e) for e in exps):
        return None
    return tuple(int(e) for e in exps)


# --- modelDescription rewrite --------------------------------------------------------
def unit_definitions(root, units):
    """A fresh <UnitDefinitions> for the units (SI base exponents where known);
    any old one is removed from root.  The caller inserts it in schema order."""
    old = root.find("UnitDefinitions")
    if old is not None:
        root.remove(old)
    ud = ET.Element("UnitDefinitions")
    for unit in units:
        u = ET.SubElement(ud, "Unit", name=unit)
        exps = base_exponents(unit)
        if exps is not None and any(exps):
            ET.SubElement(u, "BaseUnit", {k: str(e) for k, e in zip(("kg", "m", "s"), exps) if e})
    return ud


def rewrite_model_description(xml_bytes):
    """The fixed modelDescription.xml (bytes) and a list of what was changed."""
    root = ET.fromstring(xml_bytes)
    notes = []
    cs = root.find("CoSimulation")
    for k, v in FMU_OPTIONS.items():
        if cs.get(k) != str(v).lower():
            cs.set(k, str(v).lower())
            notes.append(f"CoSimulation {k}={str(v).lower()}")
    variables = root.find("ModelVariables")
    svs = list(variables)
    units = []
    for sv in svs:
        typ = sv[0]
        if typ.tag != "Real" and sv.get("variability") == "continuous":
            fixed = "fixed" if sv.get("causality") == "parameter" else "discrete"
            sv.set("variability", fixed)
            notes.append(f"{sv.get('name')}: variability {fixed}")
        if not sv.get("description"):
            raise ValueError(f"variable {sv.get('name')} has no description")
        if typ.tag == "Real":
            unit = typ.get("unit")
            if not unit:
                raise ValueError(f"Real variable {sv.get('name')} has no unit")
            if unit not in units:
                units.append(unit)
    # UnitDefinitions right after CoSimulation (schema order)
    ud = unit_definitions(root, units)
    root.insert(list(root).index(cs) + 1, ud)
    # ModelStructure
    ms = root.find("ModelStructure")
    root.remove(ms)
    ms = ET.SubElement(root, "ModelStructure")
    outputs = [(i + 1, sv) for i, sv in enumerate(svs) if sv.get("causality") == "output"]
    if outputs:
        node = ET.SubElement(ms, "Outputs")
        for idx, _ in outputs:
            ET.SubElement(node, "Unknown", index=str(idx), dependencies="")
    calc = [idx for idx, sv in outputs if sv.get("initial", "calculated") != "exact"]
    calc += [i + 1 for i, sv in enumerate(svs) if sv.get("causality") == "calculatedParameter"]
    if calc:
        node = ET.SubElement(ms, "InitialUnknowns")
        for idx in sorted(calc):
            ET.SubElement(node, "Unknown", index=str(idx))
        notes.append(f"InitialUnknowns {sorted(calc)}")
    ET.indent(root, space="  ")
    text = b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")
    return text + b"\n", notes


# --- status shim ------------------------------------------------------------------
SHIM_C = r"""
/* Status shim in front of pythonfmu 0.7.0's FMI 2.0 library (see build_fmus.py).
 * Every call returns max(status of pythonfmu, worst status logged meanwhile). */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *Comp;
typedef void *Env;
typedef void *State;
typedef unsigned int VR;
typedef int Status; /* fmi2OK 0, Warning 1, Discard 2, Error 3, Fatal 4, Pending 5 */
typedef void (*Logger)(Env, const char *, Status, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(Env, Status);
    Env componentEnvironment;
} Callbacks;

typedef struct {
    Comp inner;
    Callbacks host, mine;
    Status worst;
    int logging;
    size_t ncat;
    char **cat;
} Shim;

static void *lib;
static char lib_error[1024];

#define REAL(name, ret, args) static ret (*r_##name) args;
#define FUNCS(X) \
  X(fmi2Instantiate, Comp, (const char *, int, const char *, const char *, const Callbacks *, int, int)) \
  X(fmi2FreeInstance, void, (Comp)) \
  X(fmi2SetDebugLogging, Status, (Comp, int, size_t, const char *const *)) \
  X(fmi2SetupExperiment, Status, (Comp, int, double, double, int, double)) \
  X(fmi2EnterInitializationMode, Status, (Comp)) \
  X(fmi2ExitInitializationMode, Status, (Comp)) \
  X(fmi2Terminate, Status, (Comp)) \
  X(fmi2Reset, Status, (Comp)) \
  X(fmi2GetReal, Status, (Comp, const VR *, size_t, double *)) \
  X(fmi2GetInteger, Status, (Comp, const VR *, size_t, int *)) \
  X(fmi2GetBoolean, Status, (Comp, const VR *, size_t, int *)) \
  X(fmi2GetString, Status, (Comp, const VR *, size_t, const char **)) \
  X(fmi2SetReal, Status, (Comp, const VR *, size_t, const double *)) \
  X(fmi2SetInteger, Status, (Comp, const VR *, size_t, const int *)) \
  X(fmi2SetBoolean, Status, (Comp, const VR *, size_t, const int *)) \
  X(fmi2SetString, Status, (Comp, const VR *, size_t, const char *const *)) \
  X(fmi2GetFMUstate, Status, (Comp, State *)) \
  X(fmi2SetFMUstate, Status, (Comp, State)) \
  X(fmi2FreeFMUstate, Status, (Comp, State *)) \
  X(fmi2SerializedFMUstateSize, Status, (Comp, State, size_t *)) \
  X(fmi2SerializeFMUstate, Status, (Comp, State, char *, size_t)) \
  X(fmi2DeSerializeFMUstate, Status, (Comp, const char *, size_t, State *)) \
  X(fmi2GetDirectionalDerivative, Status, (Comp, const VR *, size_t, const VR *, size_t, const double *, double *)) \
  X(fmi2SetRealInputDerivatives, Status, (Comp, const VR *, size_t, const int *, const double *)) \
  X(fmi2GetRealOutputDerivatives, Status, (Comp, const VR *, size_t, const int *, double *)) \
  X(fmi2DoStep, Status, (Comp, double, double, int)) \
  X(fmi2CancelStep, Status, (Comp)) \
  X(fmi2GetStatus, Status, (Comp, int, Status *)) \
  X(fmi2GetRealStatus, Status, (Comp, int, double *)) \
  X(fmi2GetIntegerStatus, Status, (Comp, int, int *)) \
  X(fmi2GetBooleanStatus, Status, (Comp, int, int *)) \
  X(fmi2GetStringStatus, Status, (Comp, int, const char **))
FUNCS(REAL)

static int load(void) {
    Dl_info info;
    char path[4096];
    if (lib) return 1;
    if (!dladdr((void *)&load, &info) || !info.dli_fname) {
        snprintf(lib_error, sizeof lib_error, "status shim: cannot locate itself");
        return 0;
    }
    snprintf(path, sizeof path, "%s", info.dli_fname);
    char *slash = strrchr(path, '/');
    if (slash) slash[1] = '\0'; else path[0] = '\0';
    strncat(path, "__REAL_LIB__", sizeof path - strlen(path) - 1);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (!lib) {
        snprintf(lib_error, sizeof lib_error, "status shim: cannot load %s: %s", path, dlerror());
        return 0;
    }
#define LOAD(name, ret, args) \
    r_##name = (ret (*) args)dlsym(lib, #name); \
    if (!r_##name) { snprintf(lib_error, sizeof lib_error, "status shim: %s missing", #name); return 0; }
    FUNCS(LOAD)
    return 1;
}

/* pythonfmu's library is never dlclose'd: closing it from this library's
   destructor at process exit ran its C++ static destructors twice (heap
   corruption); it stays loaded until the process ends (as a loaded Python
   interpreter does anyway). */

static int wanted(Shim *s, Status st, const char *cat) {
    if (st >= 3) return 1;                 /* errors are always reported */
    if (!s->logging) return 0;
    if (s->ncat == 0) return 1;
    for (size_t i = 0; i < s->ncat; i++)
        if (cat && strcmp(cat, s->cat[i]) == 0) return 1;
    return 0;
}

static void shim_logger(Env env, const char *name, Status st, const char *cat, const char *msg, ...) {
    Shim *s = (Shim *)env;
    if ((st == 1 || st >= 3) && st > s->worst) s->worst = st;
    if (!s->host.logger || !wanted(s, st, cat)) return;
    /* pythonfmu passes the message as the format string without arguments:
       escape '%' so that the host's formatting reproduces it verbatim */
    size_t n = strlen(msg), extra = 0;
    for (size_t i = 0; i < n; i++) extra += msg[i] == '%';
    if (!extra) { s->host.logger(s->host.componentEnvironment, name, st, cat, msg); return; }
    char *esc = malloc(n + extra + 1);
    if (!esc) return;
    char *o = esc;
    for (size_t i = 0; i < n; i++) { *o++ = msg[i]; if (msg[i] == '%') *o++ = '%'; }
    *o = '\0';
    s->host.logger(s->host.componentEnvironment, name, st, cat, esc);
    free(esc);
}

static Status merge(Shim *s, Status r) { return s->worst > r ? s->worst : r; }

const char *fmi2GetTypesPlatform(void) { return "default"; }
const char *fmi2GetVersion(void) { return "2.0"; }

Comp fmi2Instantiate(const char *name, int type, const char *guid, const char *res,
                     const Callbacks *cb, int visible, int loggingOn) {
    Shim *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    if (cb) s->host = *cb;
    s->mine = s->host;
    s->mine.logger = shim_logger;
    s->mine.componentEnvironment = s;
    s->logging = loggingOn;
    if (!load()) {
        if (s->host.logger) s->host.logger(s->host.componentEnvironment, name, 4, "logStatusFatal", "%s", lib_error);
        free(s);
        return NULL;
    }
    s->inner = r_fmi2Instantiate(name, type, guid, res, &s->mine, visible, 1);
    if (!s->inner) { free(s); return NULL; }
    return s;
}

static void free_cats(Shim *s) {
    for (size_t i = 0; i < s->ncat; i++) free(s->cat[i]);
    free(s->cat);
    s->cat = NULL;
    s->ncat = 0;
}

void fmi2FreeInstance(Comp c) {
    Shim *s = (Shim *)c;
    if (!s) return;
    r_fmi2FreeInstance(s->inner);
    free_cats(s);
    free(s);
}

Status fmi2SetDebugLogging(Comp c, int on, size_t n, const char *const *cats) {
    Shim *s = (Shim *)c;
    free_cats(s);
    s->logging = on;
    if (n && cats) {
        s->cat = calloc(n, sizeof *s->cat);
        if (!s->cat) return 3;
        for (size_t i = 0; i < n; i++) s->cat[i] = strdup(cats[i] ? cats[i] : "");
        s->ncat = n;
    }
    return 0;
}

#define WRAP(name, params, args) \
    Status name params { Shim *s = (Shim *)c; s->worst = 0; return merge(s, r_##name args); }

WRAP(fmi2SetupExperiment, (Comp c, int td, double tol, double t0, int sd, double t1), (s->inner, td, tol, t0, sd, t1))
WRAP(fmi2EnterInitializationMode, (Comp c), (s->inner))
WRAP(fmi2ExitInitializationMode, (Comp c), (s->inner))
WRAP(fmi2Terminate, (Comp c), (s->inner))
WRAP(fmi2Reset, (Comp c), (s->inner))
WRAP(fmi2GetReal, (Comp c, const VR *vr, size_t n, double *v), (s->inner, vr, n, v))
WRAP(fmi2GetInteger, (Comp c, const VR *vr, size_t n, int *v), (s->inner, vr, n, v))
WRAP(fmi2GetBoolean, (Comp c, const VR *vr, size_t n, int *v), (s->inner, vr, n, v))
WRAP(fmi2GetString, (Comp c, const VR *vr, size_t n, const char **v), (s->inner, vr, n, v))
WRAP(fmi2SetReal, (Comp c, const VR *vr, size_t n, const double *v), (s->inner, vr, n, v))
WRAP(fmi2SetInteger, (Comp c, const VR *vr, size_t n, const int *v), (s->inner, vr, n, v))
WRAP(fmi2SetBoolean, (Comp c, const VR *vr, size_t n, const int *v), (s->inner, vr, n, v))
WRAP(fmi2SetString, (Comp c, const VR *vr, size_t n, const char *const *v), (s->inner, vr, n, v))
WRAP(fmi2GetFMUstate, (Comp c, State *st), (s->inner, st))
WRAP(fmi2SetFMUstate, (Comp c, State st), (s->inner, st))
WRAP(fmi2FreeFMUstate, (Comp c, State *st), (s->inner, st))
WRAP(fmi2SerializedFMUstateSize, (Comp c, State st, size_t *n), (s->inner, st, n))
WRAP(fmi2SerializeFMUstate, (Comp c, State st, char *b, size_t n), (s->inner, st, b, n))
WRAP(fmi2DeSerializeFMUstate, (Comp c, const char *b, size_t n, State *st), (s->inner, b, n, st))
WRAP(fmi2GetDirectionalDerivative, (Comp c, const VR *a, size_t na, const VR *b, size_t nb, const double *dv, double *df), (s->inner, a, na, b, nb, dv, df))
WRAP(fmi2SetRealInputDerivatives, (Comp c, const VR *vr, size_t n, const int *o, const double *v), (s->inner, vr, n, o, v))
WRAP(fmi2GetRealOutputDerivatives, (Comp c, const VR *vr, size_t n, const int *o, double *v), (s->inner, vr, n, o, v))
WRAP(fmi2DoStep, (Comp c, double t, double h, int nosave), (s->inner, t, h, nosave))
WRAP(fmi2CancelStep, (Comp c), (s->inner))
WRAP(fmi2GetStatus, (Comp c, int k, Status *v), (s->inner, k, v))
WRAP(fmi2GetRealStatus, (Comp c, int k, double *v), (s->inner, k, v))
WRAP(fmi2GetIntegerStatus, (Comp c, int k, int *v), (s->inner, k, v))
WRAP(fmi2GetBooleanStatus, (Comp c, int k, int *v), (s->inner, k, v))
WRAP(fmi2GetStringStatus, (Comp c, int k, const char **v), (s->inner, k, v))
"""


def build_shim(workdir):
    """Compile the status shim (linux64) into workdir; returns its path."""
    src = Path(workdir) / "status_shim.c"
    out = Path(workdir) / "status_shim.so"
    src.write_text(SHIM_C.replace("__REAL_LIB__", REAL_LIB))
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("build_fmus: a C compiler (cc) is needed for the status shim")
    subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Werror", "-fPIC", "-shared",
                    "-fvisibility=default", "-o", str(out), str(src), "-ldl"], check=True)
    return out


def postprocess(fmu, shim):
    """Rewrite modelDescription.xml and install the shim in the FMU (in place)."""
    model = fmu.stem
    buf = io.BytesIO()
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zout:
        names = zin.namelist()
        so = f"binaries/linux64/{model}.so"
        for name in names:
            data = zin.read(name)
            if name == "modelDescription.xml":
                data, notes = rewrite_model_description(data)
            elif name == so:
                zout.writestr(f"binaries/linux64/{REAL_LIB}", data)
                data = shim.read_bytes()
            zout.writestr(name, data)
    fmu.write_bytes(buf.getvalue())
    return notes


def package_files():
    """The files of the bundled hydroservo package (no caches)."""
    return sorted(p for p in PACKAGE.rglob("*") if p.is_file() and "__pycache__" not in p.parts)


def digest_files(files, extra=()):
    """SHA-256 over the files (path and content) and extra strings."""
    h = hashlib.sha256()
    for p in files:
        h.update(str(Path(p).relative_to(ROOT)).encode())
        h.update(Path(p).read_bytes())
    for e in extra:
        h.update(e.encode())
    return h.hexdigest()


def source_digest(model):
    """Digest of everything an FMU is built from (script, package, this file)."""
    return digest_files([SRC / f"{model}.py", Path(__file__).resolve()] + package_files())


def built_digest(fmu):
    """The source digest recorded in a built FMU, or None."""
    try:
        with zipfile.ZipFile(fmu) as z:
            return z.read("resources/BUILD_DIGEST.txt").decode().strip()
    except (OSError, KeyError, zipfile.BadZipFile):
        return None


def is_fresh(model, out=DEFAULT_OUT):
    """True if out/<model>.fmu was built from the current sources (and this script)."""
    return built_digest(Path(out) / f"{model}.fmu") == source_digest(model)


def build(models, out, quiet=False):
    """Build, post-process and validate the FMUs; returns {model: problems}.

    The work runs in a child process: pythonfmu's builder imports the FMU
    scripts (by module name) and puts fmu_src on sys.path, which would leave
    the calling process running the source modules instead of the FMUs'
    copies, or build a modelDescription from a script module it had loaded
    before.
    """
    return run_child(Path(__file__).resolve(), out, models, quiet)


def run_child(script, out, models, quiet=False, extra_args=()):
    """Run a build script with --json in a child process; its {model: problems}."""
    import json
    cmd = [sys.executable, str(script), "--out", str(out), "--json", *extra_args, *models]
    if quiet:
        cmd.append("--quiet")
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    lines = proc.stdout.splitlines()
    if not quiet and lines[:-1]:
        print("\n".join(lines[:-1]))
    try:
        return json.loads(lines[-1])
    except (IndexError, ValueError):
        raise RuntimeError(f"{Path(script).name} failed (exit status {proc.returncode})") from None


def _build_here(models, out, quiet=False):
    """build(), in this process."""
    from fmpy.validation import validate_fmu
    from pythonfmu import FmuBuilder

    import hydroservo  # noqa: F401  the installed copy: kernels' numba cache

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    with tempfile.TemporaryDirectory(prefix="build_fmus_") as tmp:
        shim = build_shim(tmp)
        for model in models:
            t0 = time.perf_counter()
            script = SRC / f"{model}.py"
            dest = out / f"{model}.fmu"
            stage = Path(tmp) / model
            stage.mkdir()
            # copy the package without caches: pythonfmu copies project folders whole
            pkg = stage / "hydroservo"
            shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            built = FmuBuilder.build_FMU(script, dest=stage, project_files=[pkg], **FMU_OPTIONS)
            notes = postprocess(Path(built), shim)
            with zipfile.ZipFile(built, "a") as z:
                z.writestr("resources/BUILD_DIGEST.txt", source_digest(model))
            shutil.move(str(built), dest)
            problems = validate_fmu(str(dest))
            results[model] = problems
            if not quiet:
                status = "ok" if not problems else f"{len(problems)} PROBLEM(S)"
                print(f"{dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}: {status}"
                      f" ({time.perf_counter() - t0:.2f} s)" + (f"; fixed: {', '.join(notes)}" if notes else ""))
                for p in problems:
                    print(f"    {p}")
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", help=f"models to build (default: {' '.join(MODELS)}"
                                               f" and, if present, {' '.join(OPTIONAL_MODELS)})")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default build/fmus)")
    ap.add_argument("--if-stale", action="store_true",
                    help="build only FMUs whose recorded source digest differs from the sources")
    ap.add_argument("-q", "--quiet", action="store_true")
    ap.add_argument("--json", action="store_true",
                    help="print {model: [problems]} as JSON on the last line (for build())")
    args = ap.parse_args(argv)
    models = args.models or list(MODELS) + [m for m in OPTIONAL_MODELS if (SRC / f"{m}.py").exists()]
    for m in models:
        if not (SRC / f"{m}.py").exists():
            ap.error(f"no FMU script fmu_src/{m}.py")
    if args.if_stale:
        fresh = [m for m in models if is_fresh(m, args.out)]
        models = [m for m in models if m not in fresh]
        if fresh and not args.quiet:
            print(f"up to date: {', '.join(fresh)}")
        if not models:
            if args.json:
                print("{}")
            return 0
    results = _build_here(models, args.out, args.quiet)
    if args.json:
        import json
        print(json.dumps(results))
    bad = {m: p for m, p in results.items() if p}
    if not args.models:  # the FMI 3.0 plants too (build_fmus3.py, pythonfmu3)
        bad.update({m: p for m, p in __import__("build_fmus3").build(
            out=args.out, quiet=args.quiet, if_stale=args.if_stale).items() if p})
    if bad:
        print(f"build_fmus: validation problems in {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
