/* Bind the libdl functions to their first symbol versions, so that a shim
 * linked on glibc >= 2.34 (where they moved into libc as @GLIBC_2.34) still
 * loads on glibc 2.17 (there they are @GLIBC_2.2.5, in libdl, which the shim
 * lists as needed with -Wl,--no-as-needed -ldl).  x86_64 only. */
#if defined(__linux__) && defined(__x86_64__)
#include <features.h>
#endif
#if defined(__linux__) && defined(__x86_64__) && defined(__GLIBC__)
__asm__(".symver dlopen,dlopen@GLIBC_2.2.5");
__asm__(".symver dlsym,dlsym@GLIBC_2.2.5");
__asm__(".symver dladdr,dladdr@GLIBC_2.2.5");
__asm__(".symver dlerror,dlerror@GLIBC_2.2.5");
#endif
