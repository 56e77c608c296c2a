/* Status shim in front of pythonfmu 0.7.0's FMI 2.0 library (fmubuild, FMI 2).
 *
 * Installed as binaries/<platform>/<Model>.so|.dll; pythonfmu's library is
 * renamed REAL_LIB beside it.  Every FMI call returns
 * max(status of pythonfmu, worst status logged during the call), so a bad
 * parameter logged with status error by the Python code is fmi2Error with
 * its message (stock pythonfmu can only say ST_OK, Discard or Fatal).  Errors
 * and warnings always reach the host's logger; other messages only with
 * logging on (and the categories of fmi2SetDebugLogging).
 *
 * Never a crash: a NULL instance is fmi2Error; when pythonfmu's library or
 * libpython cannot be loaded, fmi2Instantiate logs why (and where it looked
 * for libpython, pyload.h) and returns NULL.  */
#define _GNU_SOURCE
#include "glibc_compat.h"
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "portable.h"
#include "pyload.h"

#ifndef REAL_LIB
#ifdef _WIN32
#define REAL_LIB "pythonfmu-export.dll"
#else
#define REAL_LIB "pythonfmu-export.so"
#endif
#endif

typedef void *Comp;
typedef void *Env;
typedef void *State;
typedef unsigned int VR;
typedef int Status; /* fmi2OK 0, Warning 1, Discard 2, Error 3, Fatal 4, Pending 5 */
enum { ST_OK = 0, ST_WARNING = 1, ST_DISCARD = 2, ST_ERROR = 3, ST_FATAL = 4 };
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

static lib_t lib;
static char lib_error[6000];

#define REAL(name, ret, args) static ret (*r_##name) args;
#define FUNCS(X) \
  X(fmi2Instantiate, Comp, (const char *, int, const char *, const char *, const Callbacks *, int, int)) \
  X(fmi2FreeInstance, void, (Comp)) \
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

/* The exit-time abort ("corrupted double-linked list", rc 134).  pythonfmu
 * 0.7.0 keeps a static std::shared_ptr<PyState> (PySlaveInstance.cpp) whose
 * destructor is an exit handler registered when its library is loaded, and
 * resets the same shared_ptr from an __attribute__((destructor)) function
 * that runs later, at library unload: the control block is released twice
 * and the heap is corrupted; the next free (often libgfortran's destructor,
 * loaded with scipy by numba) aborts.  This exit handler, registered after
 * the library is loaded, runs first and empties the shared_ptr (both
 * pointers, at PYSTATE_OFFSET, found in the library's symbol table at build
 * time): the destructor and the reset then find nothing to release.  The
 * PyState object is left to the end of the process, as is the interpreter
 * (pyload.h: the shim starts Python itself, so pythonfmu's worker thread has
 * already returned and never calls Py_Finalize). */
#if defined(PYSTATE_OFFSET) && !defined(_WIN32)
static void **pystate_slot;

static void release_pystate(void) {
    void **p = pystate_slot;
    if (p && ((p[0] == NULL) == (p[1] == NULL))) { p[0] = NULL; p[1] = NULL; }
}

static void arm_exit_fix(void *sym) {
    Dl_info info;
    if (!dladdr(sym, &info) || !info.dli_fbase) return;
    pystate_slot = (void **)((char *)info.dli_fbase + PYSTATE_OFFSET);
    atexit(release_pystate);
}
#else
static void arm_exit_fix(void *sym) { (void)sym; }
#endif

static int load(void) {
    char path[4096];
    if (lib) return 1;
    if (!ensure_python()) {
        snprintf(lib_error, sizeof lib_error,
                 "status shim: no Python found: this FMU needs CPython >= 3.8 with its shared "
                 "library (libpython3.X.so); set HYDROSERVO_LIBPYTHON to its path. Looked in: %s",
                 py_where);
        return 0;
    }
    if (!self_dir(path, sizeof path, (void *)&load)) {
        snprintf(lib_error, sizeof lib_error, "status shim: cannot locate itself");
        return 0;
    }
    strncat(path, REAL_LIB, sizeof path - strlen(path) - 1);
    lib_t h = lib_open(path);
    if (!h) {
        snprintf(lib_error, sizeof lib_error, "status shim: cannot load %s: %s", path, lib_error_text());
        return 0;
    }
#define LOAD(name, ret, args) \
    r_##name = (ret (*) args)lib_sym(h, #name); \
    if (!r_##name) { snprintf(lib_error, sizeof lib_error, "status shim: %s missing in %s", #name, path); return 0; }
    FUNCS(LOAD)
    lib = h;
    arm_exit_fix((void *)r_fmi2Instantiate);
    return 1;
}

static int wanted(Shim *s, Status st, const char *cat) {
    if (st >= ST_ERROR) return 1;                 /* errors are always reported */
    if (!s->logging) return 0;
    if (s->ncat == 0) return 1;
    for (size_t i = 0; i < s->ncat; i++)
        if (cat && strcmp(cat, s->cat[i]) == 0) return 1;
    return 0;
}

static void shim_logger(Env env, const char *name, Status st, const char *cat, const char *msg, ...) {
    Shim *s = (Shim *)env;
    if (!s || !msg) return;
    if ((st == ST_WARNING || st >= ST_ERROR) && st > s->worst) s->worst = st;
    if (!s->host.logger || !wanted(s, st, cat)) return;
    /* pythonfmu passes the message as the format string without arguments:
       escape '%' so that the host's formatting reproduces it verbatim */
    size_t n = strlen(msg), extra = 0;
    for (size_t i = 0; i < n; i++) extra += msg[i] == '%';
    if (!extra) { s->host.logger(s->host.componentEnvironment, name, st, cat, msg); return; }
    char *esc = malloc(n + extra + 1);
    if (!esc) { s->host.logger(s->host.componentEnvironment, name, st, cat, "%s", msg); return; }
    char *o = esc;
    for (size_t i = 0; i < n; i++) { *o++ = msg[i]; if (msg[i] == '%') *o++ = '%'; }
    *o = '\0';
    s->host.logger(s->host.componentEnvironment, name, st, cat, esc);
    free(esc);
}

static Status merge(Shim *s, Status r) { return s->worst > r ? s->worst : r; }

SHIM_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
SHIM_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

SHIM_EXPORT Comp fmi2Instantiate(const char *name, int type, const char *guid, const char *res,
                                 const Callbacks *cb, int visible, int loggingOn) {
    Logger log = cb ? cb->logger : NULL;
    Env env = cb ? cb->componentEnvironment : NULL;
    const char *who = name ? name : "?";
    if (!load()) {
        if (log) log(env, who, ST_ERROR, "logStatusError", "%s", lib_error);
        else fprintf(stderr, "%s: %s\n", who, lib_error);
        return NULL;
    }
    if (!name || !guid || !cb) {
        if (log) log(env, who, ST_ERROR, "logStatusError",
                     "fmi2Instantiate: instanceName, fmuGUID and functions must not be NULL");
        return NULL;
    }
    Shim *s = calloc(1, sizeof *s);
    if (!s) {
        if (log) log(env, who, ST_ERROR, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    s->host = *cb;
    s->mine = s->host;
    s->mine.logger = shim_logger;
    s->mine.componentEnvironment = s;
    s->logging = loggingOn;
    s->inner = r_fmi2Instantiate(name, type, guid, res, &s->mine, visible, 1);
    if (!s->inner) {
        if (log) log(env, who, ST_ERROR, "logStatusError",
                     "fmi2Instantiate: the Python FMU could not be instantiated (see the messages before; "
                     "resource location %s)", res ? res : "(null)");
        free(s);
        return NULL;
    }
    return s;
}

static void free_cats(Shim *s) {
    for (size_t i = 0; i < s->ncat; i++) free(s->cat[i]);
    free(s->cat);
    s->cat = NULL;
    s->ncat = 0;
}

SHIM_EXPORT void fmi2FreeInstance(Comp c) {
    Shim *s = (Shim *)c;
    if (!s) return;
    if (lib && s->inner) r_fmi2FreeInstance(s->inner);
    free_cats(s);
    free(s);
}

SHIM_EXPORT Status fmi2SetDebugLogging(Comp c, int on, size_t n, const char *const *cats) {
    Shim *s = (Shim *)c;
    if (!s) return ST_ERROR;
    free_cats(s);
    s->logging = on;
    if (n && cats) {
        s->cat = calloc(n, sizeof *s->cat);
        if (!s->cat) return ST_ERROR;
        for (size_t i = 0; i < n; i++) s->cat[i] = strdup(cats[i] ? cats[i] : "");
        s->ncat = n;
    }
    return ST_OK;
}

/* a NULL instance (e.g. after a failed fmi2Instantiate) is an error, not a crash */
#define WRAP(name, params, args) \
    SHIM_EXPORT Status name params { \
        Shim *s = (Shim *)c; \
        if (!s || !s->inner) return ST_ERROR; \
        s->worst = ST_OK; \
        return merge(s, r_##name args); \
    }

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
