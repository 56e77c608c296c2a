/* Status shim in front of pythonfmu3 0.3.4's FMI 3.0 library (fmubuild, FMI 3).
 *
 * Installed as binaries/<platform>/<Model>.so; pythonfmu3's library is
 * renamed REAL_LIB beside it.  The shim forwards every FMI 3 function and
 *
 * - returns the worst status logged during the call (the Python code logs
 *   bad parameters and inputs with status error and never raises; stock
 *   pythonfmu3 returns fmi3OK for them);
 * - fixes fmi3Terminate, which in pythonfmu3 0.3.4 returns fmi3Fatal after a
 *   *successful* terminate (cppfmu/fmi_functions.cpp): it returns fmi3OK;
 * - sets the output arguments of fmi3DoStep that pythonfmu3 leaves
 *   unwritten (eventHandlingNeeded, earlyReturn = false; lastSuccessfulTime
 *   = t + h);
 * - refuses fmi3InstantiateScheduledExecution (pythonfmu3 throws a C++
 *   exception out of an extern "C" function there);
 * - fixes a use-after-free at process exit: pythonfmu3 resets its static
 *   std::shared_ptr<PyState> from a library destructor that runs after the
 *   shared_ptr's own destructor (exit handlers run first), which corrupted
 *   the heap ("corrupted double-linked list"); the shim registers an exit
 *   handler, after loading the library, that resets the pointer while it
 *   is alive;
 * - loads and starts CPython when the process has none (pyload.h);
 * - never crashes on a NULL instance (fmi3Error) and logs every failure.
 *
 * Errors and warnings always reach the host's logger, other messages only
 * with logging on.  The inner library gets its own instance environment.
 * The forwarders at the end cover every function of fmi3FunctionTypes.h
 * (tests/test_fmi3.py checks the list against the header). */
#define _GNU_SOURCE
#include "glibc_compat.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"

#include "portable.h"
#include "pyload.h"

#ifndef REAL_LIB
#define REAL_LIB "pythonfmu3-export.so"
#endif

typedef struct {
    fmi3Instance inner;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
    fmi3Status worst;
    int logging;
} Shim;

static lib_t lib;
static int lib_failed;
static char lib_error[6000];
static void (*fin)(void);

static void release_py_state(void) { if (fin) fin(); }

static int load(void) {
    char path[4096];
    if (lib) return 1;
    if (lib_failed) return 0;
    lib_failed = 1;
    if (!ensure_python()) {
        snprintf(lib_error, sizeof lib_error,
                 "status shim: no Python found: this FMU needs CPython >= 3.9 with its shared "
                 "library (libpython3.X.so); set HYDROSERVO_LIBPYTHON to its path. Looked in: %s",
                 py_where);
        return 0;
    }
    if (!self_dir(path, sizeof path, (void *)&load)) {
        snprintf(lib_error, sizeof lib_error, "status shim: cannot locate itself");
        return 0;
    }
    strncat(path, REAL_LIB, sizeof path - strlen(path) - 1);
    lib = lib_open(path);
    if (!lib) {
        snprintf(lib_error, sizeof lib_error, "status shim: cannot load %s: %s", path, lib_error_text());
        return 0;
    }
    lib_failed = 0;
    /* pythonfmu3's library keeps a static std::shared_ptr<PyState> and
       resets it from an __attribute__((destructor)) function: at process
       exit the shared_ptr's own destructor (an exit handler) has run
       before, and the reset then releases the freed control block again.
       An exit handler registered now runs before the shared_ptr's
       destructor and resets it while it is alive; the later reset finds it
       empty. */
    fin = (void (*)(void))lib_sym(lib, "finalizePythonInterpreter");
    if (fin) atexit(release_py_state);
    return 1;
}

static void *real(const char *name) {
    if (!load()) return NULL;
    void *f = lib_sym(lib, name);
    if (!f) snprintf(lib_error, sizeof lib_error, "status shim: %s missing in %s", name, REAL_LIB);
    return f;
}

static void shim_logger(fmi3InstanceEnvironment env, fmi3Status st, fmi3String cat, fmi3String msg) {
    Shim *s = (Shim *)env;
    if (!s) return;
    if ((st == fmi3Warning || st >= fmi3Error) && st > s->worst) s->worst = st;
    if (!s->logger) return;
    if (st >= fmi3Warning && st != fmi3Discard) { s->logger(s->env, st, cat, msg); return; }
    if (s->logging) s->logger(s->env, st, cat, msg);
}

static fmi3Status merge(Shim *s, fmi3Status r) { return s->worst > r ? s->worst : r; }

static void fail_load(fmi3InstanceEnvironment env, fmi3LogMessageCallback cb) {
    const char *msg = lib_error[0] ? lib_error : "status shim: symbol missing";
    if (cb) cb(env, fmi3Error, "logStatusError", msg);
    else fprintf(stderr, "%s\n", msg);
}

/* pythonfmu3 0.3.4 crashes (SIGSEGV) in instantiate when the FMU's script
 * does not import (PyErr_Print, then it reads the cleared exception).  The
 * shim imports the script module first, in Python, and turns a failure into
 * fmi3Error with the traceback; the later import by pythonfmu3 then finds
 * the module in sys.modules.  Returns 1 when the module imports. */
static int preflight(fmi3String resourcePath, fmi3InstanceEnvironment env, fmi3LogMessageCallback cb) {
#ifdef _WIN32
    (void)resourcePath; (void)env; (void)cb;
    return 1;
#else
    int (*ensure)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "PyGILState_Release");
    int (*run)(const char *, void *) = (int (*)(const char *, void *))dlsym(RTLD_DEFAULT, "PyRun_SimpleStringFlags");
    void *(*import)(const char *) = (void *(*)(const char *))dlsym(RTLD_DEFAULT, "PyImport_ImportModule");
    void *(*getattr)(void *, const char *) = (void *(*)(void *, const char *))dlsym(RTLD_DEFAULT, "PyObject_GetAttrString");
    const char *(*utf8)(void *) = (const char *(*)(void *))dlsym(RTLD_DEFAULT, "PyUnicode_AsUTF8");
    void (*decref)(void *) = (void (*)(void *))dlsym(RTLD_DEFAULT, "Py_DecRef");
    if (!ensure || !release || !run || !import || !getattr || !utf8 || !decref || !resourcePath) return 1;
    if (strstr(resourcePath, "'''") || strlen(resourcePath) > 4000) return 1;
    static char code[8192];
    snprintf(code, sizeof code,
             "import sys as _s\n"
             "def _hydroservo_preflight(res):\n"
             "    import os, importlib, traceback\n"
             "    try:\n"
             "        if res.startswith('file://'): res = res[7:]\n"
             "        res = res.replace('%%20', ' ')\n"
             "        with open(os.path.join(res, 'slavemodule.txt')) as f: name = f.readline().strip()\n"
             "        if res not in _s.path: _s.path.insert(0, res)\n"
             "        importlib.import_module(name)\n"
             "        return ''\n"
             "    except BaseException:\n"
             "        return traceback.format_exc()\n"
             "_s._hydroservo_preflight = _hydroservo_preflight(r'''%s''')\n"
             "del _hydroservo_preflight\n", resourcePath);
    int gil = ensure();
    int ok = 1;
    char msg[4096] = "";
    if (run(code, NULL) != 0) {
        snprintf(msg, sizeof msg, "fmi3Instantiate: the shim's import check of the FMU script failed");
        ok = 0;
    } else {
        void *sys = import("sys");
        void *val = sys ? getattr(sys, "_hydroservo_preflight") : NULL;
        const char *text = val ? utf8(val) : NULL;
        if (text && *text) {
            snprintf(msg, sizeof msg, "fmi3Instantiate: the FMU's Python script does not import:\n%s", text);
            ok = 0;
        }
        if (val) decref(val);
        if (sys) decref(sys);
    }
    release(gil);
    if (!ok) {
        if (cb) cb(env, fmi3Error, "logStatusError", msg);
        else fprintf(stderr, "%s\n", msg);
    }
    return ok;
#endif
}

static void fail_inner(fmi3InstanceEnvironment env, fmi3LogMessageCallback cb, fmi3String resourcePath) {
    char msg[4200];
    snprintf(msg, sizeof msg, "fmi3Instantiate: the Python FMU could not be instantiated (see the "
             "messages before; resource path %s)", resourcePath ? resourcePath : "(null)");
    if (cb) cb(env, fmi3Error, "logStatusError", msg);
    else fprintf(stderr, "%s\n", msg);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String token,
    fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
    fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    fmi3InstantiateModelExchangeTYPE *f = (fmi3InstantiateModelExchangeTYPE *)real("fmi3InstantiateModelExchange");
    if (!f) { fail_load(env, logMessage); return NULL; }
    if (!preflight(resourcePath, env, logMessage)) return NULL;
    Shim *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->env = env; s->logger = logMessage; s->logging = loggingOn;
    s->inner = f(instanceName, token, resourcePath, visible, fmi3True, s, shim_logger);
    if (!s->inner) { fail_inner(env, logMessage, resourcePath); free(s); return NULL; }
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
    if (!preflight(resourcePath, env, logMessage)) return NULL;
    Shim *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->env = env; s->logger = logMessage; s->logging = loggingOn;
    s->inner = f(instanceName, token, resourcePath, visible, fmi3True, eventModeUsed,
                 earlyReturnAllowed, requiredIntermediateVariables, nRequired, s, shim_logger,
                 intermediateUpdate);
    if (!s->inner) { fail_inner(env, logMessage, resourcePath); free(s); return NULL; }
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
    fmi3FreeInstanceTYPE *f = lib ? (fmi3FreeInstanceTYPE *)real("fmi3FreeInstance") : NULL;
    if (f && s->inner) f(s->inner);
    free(s);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    Shim *s = (Shim *)instance;
    (void)nCategories; (void)categories;
    if (!s) return fmi3Error;
    s->logging = loggingOn;  /* the inner library always logs; the shim filters */
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Shim *s = (Shim *)instance;
    if (!s || !s->inner) return fmi3Error;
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
    if (!s || !s->inner) return fmi3Error;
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

/* Every other function: forwarded; a NULL instance is fmi3Error. */
#define FORWARD(name, params, args) \
    fmi3Status name params { \
        Shim *s = (Shim *)instance; \
        if (!s || !s->inner) return fmi3Error; \
        name##TYPE *f = (name##TYPE *)real(#name); \
        if (!f) return fmi3Error; \
        s->worst = fmi3OK; \
        return merge(s, f args); \
    }

FORWARD(fmi3EnterInitializationMode, (fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance, fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime), (s->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
FORWARD(fmi3ExitInitializationMode, (fmi3Instance instance), (s->inner))
FORWARD(fmi3EnterEventMode, (fmi3Instance instance), (s->inner))
FORWARD(fmi3Reset, (fmi3Instance instance), (s->inner))
FORWARD(fmi3GetFloat32, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float32 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetFloat64, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetInt8, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int8 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetUInt8, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt8 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetInt16, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int16 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetUInt16, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt16 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetInt32, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int32 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetUInt32, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt32 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetInt64, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int64 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetUInt64, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetBoolean, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Boolean values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetString, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3String values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3GetBinary, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues), (s->inner, valueReferences, nValueReferences, valueSizes, values, nValues))
FORWARD(fmi3GetClock, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Clock values[]), (s->inner, valueReferences, nValueReferences, values))
FORWARD(fmi3SetFloat32, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float32 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetFloat64, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetInt8, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int8 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetUInt8, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt8 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetInt16, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int16 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetUInt16, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt16 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetInt32, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetUInt32, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt32 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetInt64, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int64 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetUInt64, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetBoolean, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Boolean values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetString, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3String values[], size_t nValues), (s->inner, valueReferences, nValueReferences, values, nValues))
FORWARD(fmi3SetBinary, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[], size_t nValues), (s->inner, valueReferences, nValueReferences, valueSizes, values, nValues))
FORWARD(fmi3SetClock, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Clock values[]), (s->inner, valueReferences, nValueReferences, values))
FORWARD(fmi3GetNumberOfVariableDependencies, (fmi3Instance instance, fmi3ValueReference valueReference, size_t* nDependencies), (s->inner, valueReference, nDependencies))
FORWARD(fmi3GetVariableDependencies, (fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], size_t nDependencies), (s->inner, dependent, elementIndicesOfDependent, independents, elementIndicesOfIndependents, dependencyKinds, nDependencies))
FORWARD(fmi3GetFMUState, (fmi3Instance instance, fmi3FMUState* FMUState), (s->inner, FMUState))
FORWARD(fmi3SetFMUState, (fmi3Instance instance, fmi3FMUState FMUState), (s->inner, FMUState))
FORWARD(fmi3FreeFMUState, (fmi3Instance instance, fmi3FMUState* FMUState), (s->inner, FMUState))
FORWARD(fmi3SerializedFMUStateSize, (fmi3Instance instance, fmi3FMUState FMUState, size_t* size), (s->inner, FMUState, size))
FORWARD(fmi3SerializeFMUState, (fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size), (s->inner, FMUState, serializedState, size))
FORWARD(fmi3DeserializeFMUState, (fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState* FMUState), (s->inner, serializedState, size, FMUState))
FORWARD(fmi3GetDirectionalDerivative, (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity), (s->inner, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))
FORWARD(fmi3GetAdjointDerivative, (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity), (s->inner, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))
FORWARD(fmi3EnterConfigurationMode, (fmi3Instance instance), (s->inner))
FORWARD(fmi3ExitConfigurationMode, (fmi3Instance instance), (s->inner))
FORWARD(fmi3GetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]), (s->inner, valueReferences, nValueReferences, intervals, qualifiers))
FORWARD(fmi3GetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]), (s->inner, valueReferences, nValueReferences, counters, resolutions, qualifiers))
FORWARD(fmi3GetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 shifts[]), (s->inner, valueReferences, nValueReferences, shifts))
FORWARD(fmi3GetShiftFraction, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]), (s->inner, valueReferences, nValueReferences, counters, resolutions))
FORWARD(fmi3SetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 intervals[]), (s->inner, valueReferences, nValueReferences, intervals))
FORWARD(fmi3SetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]), (s->inner, valueReferences, nValueReferences, counters, resolutions))
FORWARD(fmi3SetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 shifts[]), (s->inner, valueReferences, nValueReferences, shifts))
FORWARD(fmi3SetShiftFraction, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]), (s->inner, valueReferences, nValueReferences, counters, resolutions))
FORWARD(fmi3EvaluateDiscreteStates, (fmi3Instance instance), (s->inner))
FORWARD(fmi3UpdateDiscreteStates, (fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate, fmi3Boolean* terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged, fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined, fmi3Float64* nextEventTime), (s->inner, discreteStatesNeedUpdate, terminateSimulation, nominalsOfContinuousStatesChanged, valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime))
FORWARD(fmi3EnterContinuousTimeMode, (fmi3Instance instance), (s->inner))
FORWARD(fmi3CompletedIntegratorStep, (fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation), (s->inner, noSetFMUStatePriorToCurrentPoint, enterEventMode, terminateSimulation))
FORWARD(fmi3SetTime, (fmi3Instance instance, fmi3Float64 time), (s->inner, time))
FORWARD(fmi3SetContinuousStates, (fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates), (s->inner, continuousStates, nContinuousStates))
FORWARD(fmi3GetContinuousStateDerivatives, (fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates), (s->inner, derivatives, nContinuousStates))
FORWARD(fmi3GetEventIndicators, (fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators), (s->inner, eventIndicators, nEventIndicators))
FORWARD(fmi3GetContinuousStates, (fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates), (s->inner, continuousStates, nContinuousStates))
FORWARD(fmi3GetNominalsOfContinuousStates, (fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates), (s->inner, nominals, nContinuousStates))
FORWARD(fmi3GetNumberOfEventIndicators, (fmi3Instance instance, size_t* nEventIndicators), (s->inner, nEventIndicators))
FORWARD(fmi3GetNumberOfContinuousStates, (fmi3Instance instance, size_t* nContinuousStates), (s->inner, nContinuousStates))
FORWARD(fmi3EnterStepMode, (fmi3Instance instance), (s->inner))
FORWARD(fmi3GetOutputDerivatives, (fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues), (s->inner, valueReferences, nValueReferences, orders, values, nValues))
FORWARD(fmi3ActivateModelPartition, (fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime), (s->inner, clockReference, activationTime))
