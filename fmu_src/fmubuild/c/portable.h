/* Dynamic loading for the status shims: POSIX dlopen or Win32 LoadLibrary. */
#ifndef HYDROSERVO_PORTABLE_H
#define HYDROSERVO_PORTABLE_H
#include <stdio.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
#define SHIM_EXPORT __declspec(dllexport)
typedef HMODULE lib_t;
static lib_t lib_open(const char *path) { return LoadLibraryExA(path, NULL, LOAD_WITH_ALTERED_SEARCH_PATH); }
static void *lib_sym(lib_t h, const char *name) { return (void *)GetProcAddress(h, name); }
static const char *lib_error_text(void) {
    static char buf[64];
    snprintf(buf, sizeof buf, "Windows error %lu", (unsigned long)GetLastError());
    return buf;
}
/* the folder of this DLL, with a trailing separator */
static int self_dir(char *out, size_t n, void *addr) {
    HMODULE me = NULL;
    if (!GetModuleHandleExA(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            (LPCSTR)addr, &me)) return 0;
    DWORD len = GetModuleFileNameA(me, out, (DWORD)n);
    if (len == 0 || len >= n) return 0;
    char *slash = strrchr(out, '\\');
    if (!slash) slash = strrchr(out, '/');
    if (slash) slash[1] = '\0'; else out[0] = '\0';
    return 1;
}
#else
#include <dlfcn.h>
#define SHIM_EXPORT __attribute__((visibility("default")))
typedef void *lib_t;
/* never dlclose'd: pythonfmu's library holds the interpreter state and C++
   statics; it stays loaded until the process ends */
static lib_t lib_open(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE); }
static void *lib_sym(lib_t h, const char *name) { return dlsym(h, name); }
static const char *lib_error_text(void) { const char *e = dlerror(); return e ? e : "unknown error"; }
static int self_dir(char *out, size_t n, void *addr) {
    Dl_info info;
    if (!dladdr(addr, &info) || !info.dli_fname) return 0;
    snprintf(out, n, "%s", info.dli_fname);
    char *slash = strrchr(out, '/');
    if (slash) slash[1] = '\0'; else out[0] = '\0';
    return 1;
}
#endif
#endif
