/* Finding and starting CPython for the status shims (status_shim2.c, status_shim3.c).
 *
 * pythonfmu's library is not linked to libpython: it needs the Python C API
 * in the process.  A Python host (fmpy, libcosimpy) has it; a C host (fmusim,
 * fmi4c, a Modelica tool) has not.  Then the shim loads libpython itself, with
 * RTLD_GLOBAL so that pythonfmu's library binds to it, from the first of
 *
 *   1. $HYDROSERVO_LIBPYTHON (the path of a libpython3.X.so);
 *   2. the `python3` on PATH, asked through sysconfig (LIBDIR/LDLIBRARY,
 *      LIBDIR/INSTSONAME, LIBDIR/MULTIARCH/INSTSONAME: Debian 12's python3
 *      gives LIBDIR /usr/lib/x86_64-linux-gnu, Debian 11's and Ubuntu
 *      20.04's /usr/lib with the library in /usr/lib/x86_64-linux-gnu);
 *   3. the usual library folders (/usr/lib/x86_64-linux-gnu, /usr/lib64,
 *      /usr/lib, /usr/local/lib, or the colon-separated list
 *      $HYDROSERVO_LIBPYTHON_FOLDERS), libpython3.14 down to libpython3.8;
 *
 * and starts the interpreter (Py_InitializeEx(0), then releases the GIL as a
 * Python host would).  Python started here is never finalized: it ends with
 * the process (pythonfmu's own exit-time Py_Finalize, which ran the C++ and
 * Fortran runtime destructors of the loaded extensions in the wrong order,
 * does not run when the interpreter was already initialized).  If no
 * libpython is found the caller logs py_where (every place that was tried)
 * and returns an error status.
 *
 * Windows: not implemented (the host must provide python3X.dll on PATH). */
#ifndef HYDROSERVO_PYLOAD_H
#define HYDROSERVO_PYLOAD_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef _WIN32
static char py_where[256] = "";
static int ensure_python(void) { return 1; }
#else
#include <dlfcn.h>
#include <wchar.h>

static char py_where[4096];
static int py_started;

static void where_add(const char *what) {
    size_t n = strlen(py_where);
    if (n + 3 < sizeof py_where)
        snprintf(py_where + n, sizeof py_where - n, "%s%s", n ? "; " : "", what);
}

static int py_symbols_present(void *h) {
    return dlsym(h, "Py_IsInitialized") && dlsym(h, "Py_InitializeEx") && dlsym(h, "PyEval_SaveThread");
}

static void *try_libpython(const char *path) {
    if (!path || !*path) return NULL;
    void *h = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
    if (!h) {
        char msg[1200];
        const char *e = dlerror();
        snprintf(msg, sizeof msg, "%s (%s)", path, e ? e : "cannot load");
        where_add(msg);
        return NULL;
    }
    if (!py_symbols_present(h)) {
        char msg[1200];
        snprintf(msg, sizeof msg, "%s (not a libpython)", path);
        where_add(msg);
        return NULL;  /* left loaded: harmless */
    }
    return h;
}

static void *libpython_from_path_python3(void) {
    FILE *p = popen("python3 -c \"import sysconfig as s, os, sys; "
                    "d = s.get_config_var('LIBDIR') or ''; "
                    "v = sys.version_info; "
                    "print('%d.%d' % v[:2]); "
                    "[print(os.path.join(d, s.get_config_var(k) or '')) for k in ('LDLIBRARY', 'INSTSONAME')]; "
                    "print(os.path.join(d, s.get_config_var('MULTIARCH') or '', s.get_config_var('INSTSONAME') or ''))\" "
                    "</dev/null 2>/dev/null", "r");
    char line[1024], ver[32] = "";
    void *h = NULL;
    if (!p) { where_add("python3 on PATH (cannot run it)"); return NULL; }
    int first = 1, any = 0;
    while (fgets(line, sizeof line, p)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (first) { snprintf(ver, sizeof ver, "%s", line); first = 0; continue; }
        any = 1;
        size_t n = strlen(line);
        if (h || n < 4 || (strcmp(line + n - 3, ".so") && !strstr(line, ".so."))) {
            if (!h && n) { char msg[1100]; snprintf(msg, sizeof msg, "%s (python3 %s: no shared library)", line, ver); where_add(msg); }
            continue;
        }
        h = try_libpython(line);
    }
    pclose(p);
    if (!any && !h) where_add("python3 on PATH (not found or no sysconfig answer)");
    return h;
}

static void *libpython_from_folders(void) {
    static const char *defaults = "/usr/lib/x86_64-linux-gnu:/usr/lib64:/usr/lib:/usr/local/lib";
    static const char *fmts[] = {"%s/libpython3.%d.so.1.0", "%s/libpython3.%d.so", NULL};
    const char *env = getenv("HYDROSERVO_LIBPYTHON_FOLDERS");
    const char *list = env ? env : defaults;
    char path[1200], dirs[2048];
    snprintf(dirs, sizeof dirs, "%s", list);
    for (int v = 14; v >= 8; v--) {
        char copy[2048];
        snprintf(copy, sizeof copy, "%s", dirs);
        for (char *save = NULL, *d = strtok_r(copy, ":", &save); d; d = strtok_r(NULL, ":", &save))
            for (int f = 0; fmts[f]; f++) {
                snprintf(path, sizeof path, fmts[f], d, v);
                void *h = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
                if (h && py_symbols_present(h)) return h;
            }
    }
    char msg[2300];
    snprintf(msg, sizeof msg, "libpython3.14 .. 3.8 (.so[.1.0]) in %s%s (none loadable)", dirs,
             env ? " ($HYDROSERVO_LIBPYTHON_FOLDERS)" : "");
    where_add(msg);
    return NULL;
}

/* The Python home that belongs to the libpython the shim loaded: the folder
 * above the library's "lib" folder (/usr for /usr/lib/x86_64-linux-gnu/
 * libpython3.11.so, <prefix> for <prefix>/lib/libpython3.X.so), if it holds
 * lib/python3.X/os.py.  Otherwise Python guesses its home from the `python3`
 * on PATH, which may be another installation.  $PYTHONHOME wins. */
static void set_python_home(void *h) {
    static wchar_t *home;
    Dl_info info;
    void *sym = dlsym(h, "Py_IsInitialized");
    if (getenv("PYTHONHOME") || !sym || !dladdr(sym, &info) || !info.dli_fname) return;
    char dir[1024], probe[1200];
    snprintf(dir, sizeof dir, "%s", info.dli_fname);
    char *lib = strstr(dir, "/lib/"), *next;
    while (lib && (next = strstr(lib + 1, "/lib/"))) lib = next;
    if (!lib) return;
    const char *base = strrchr(info.dli_fname, '/');
    int minor = 0;
    if (!base || sscanf(base, "/libpython3.%d", &minor) != 1) return;
    *lib = '\0';
    snprintf(probe, sizeof probe, "%s/lib/python3.%d/os.py", dir, minor);
    FILE *f = fopen(probe, "r");
    if (!f) return;
    fclose(f);
    wchar_t *(*decode)(const char *, size_t *) = (wchar_t *(*)(const char *, size_t *))dlsym(h, "Py_DecodeLocale");
    void (*set_home)(const wchar_t *) = (void (*)(const wchar_t *))dlsym(h, "Py_SetPythonHome");
    if (!decode || !set_home) return;
    home = decode(dir, NULL);
    if (home) set_home(home);
}

/* 1 when the Python C API is in the process and the interpreter runs. */
static int ensure_python(void) {
    void *h = NULL;
    if (py_symbols_present(RTLD_DEFAULT)) {
        h = RTLD_DEFAULT;
    } else {
        py_where[0] = '\0';
        const char *env = getenv("HYDROSERVO_LIBPYTHON");
        if (env && *env) h = try_libpython(env);
        else where_add("$HYDROSERVO_LIBPYTHON (not set)");
        if (!h) h = libpython_from_path_python3();
        if (!h) h = libpython_from_folders();
        if (!h) return 0;
    }
    int (*is_init)(void) = (int (*)(void))dlsym(h, "Py_IsInitialized");
    if (!is_init()) {
        void (*init)(int) = (void (*)(int))dlsym(h, "Py_InitializeEx");
        void *(*save)(void) = (void *(*)(void))dlsym(h, "PyEval_SaveThread");
        set_python_home(h);
        init(0);          /* no signal handlers: the host owns them */
        save();           /* release the GIL, as a Python host calling C does */
        py_started = 1;
    }
    return 1;
}
#endif
#endif
