/* The glibc 2.17 floor of pythonfmu's library as fmubuild builds it
 * (fmubuild/exportlib.py): linked into libpythonfmu-export.so with
 * libstdc++ linked statically, so that the library needs no libstdc++ of the
 * host and no glibc symbol version newer than 2.17.
 *
 * A compiler on a newer glibc binds libstdc++'s and pythonfmu's references
 * to the newest symbol versions:
 *
 * - pthread_* @GLIBC_2.34 (glibc 2.34 moved libpthread into libc): bound
 *   here to their first versions, @GLIBC_2.2.5 (on glibc < 2.34 in
 *   libpthread.so.0, which the library lists as needed);
 * - fstat64 @GLIBC_2.33 (a function since 2.33, before only
 *   __fxstat64(_STAT_VER, ...), _STAT_VER = 1 on x86_64);
 * - getentropy @GLIBC_2.25, arc4random @GLIBC_2.36 (std::random_device,
 *   linked but unused by pythonfmu): read from /dev/urandom;
 * - __libc_single_threaded @GLIBC_2.32 (GCC 11+'s ext/atomicity.h skips
 *   the atomic reference counts when it is set): defined here, hidden, as 0,
 *   "the process may have threads", so reference counts stay atomic, as on
 *   a glibc without it.
 *
 * Every reference to a function NAME is redirected to __wrap_NAME by the
 * linker (-Wl,--wrap=NAME; exportlib.py reads the names from this file). */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <stddef.h>
#include <stdlib.h>
#include <sys/stat.h>
#include <unistd.h>

#if !defined(__linux__) || !defined(__x86_64__) || !defined(__GLIBC__)
#error "glibc217.c is for x86_64 Linux with glibc"
#endif

__attribute__((visibility("hidden"))) char __libc_single_threaded = 0;

#define FIRST_VERSION(name) __asm__(".symver " #name "_v2_2_5, " #name "@GLIBC_2.2.5")

int pthread_create_v2_2_5(pthread_t *, const pthread_attr_t *, void *(*)(void *), void *);
int pthread_join_v2_2_5(pthread_t, void **);
int pthread_detach_v2_2_5(pthread_t);
int pthread_once_v2_2_5(pthread_once_t *, void (*)(void));
int pthread_key_create_v2_2_5(pthread_key_t *, void (*)(void *));
int __pthread_key_create_v2_2_5(pthread_key_t *, void (*)(void *));
int pthread_key_delete_v2_2_5(pthread_key_t);
void *pthread_getspecific_v2_2_5(pthread_key_t);
int pthread_setspecific_v2_2_5(pthread_key_t, const void *);
int __fxstat64_v2_2_5(int, int, struct stat64 *);
FIRST_VERSION(pthread_create);
FIRST_VERSION(pthread_join);
FIRST_VERSION(pthread_detach);
FIRST_VERSION(pthread_once);
FIRST_VERSION(pthread_key_create);
FIRST_VERSION(__pthread_key_create);
FIRST_VERSION(pthread_key_delete);
FIRST_VERSION(pthread_getspecific);
FIRST_VERSION(pthread_setspecific);
FIRST_VERSION(__fxstat64);

int __wrap_pthread_create(pthread_t *t, const pthread_attr_t *a, void *(*f)(void *), void *arg) {
    return pthread_create_v2_2_5(t, a, f, arg);
}
int __wrap_pthread_join(pthread_t t, void **ret) { return pthread_join_v2_2_5(t, ret); }
int __wrap_pthread_detach(pthread_t t) { return pthread_detach_v2_2_5(t); }
int __wrap_pthread_once(pthread_once_t *once, void (*f)(void)) { return pthread_once_v2_2_5(once, f); }
int __wrap_pthread_key_create(pthread_key_t *k, void (*d)(void *)) { return pthread_key_create_v2_2_5(k, d); }
int __wrap___pthread_key_create(pthread_key_t *k, void (*d)(void *)) { return __pthread_key_create_v2_2_5(k, d); }
int __wrap_pthread_key_delete(pthread_key_t k) { return pthread_key_delete_v2_2_5(k); }
void *__wrap_pthread_getspecific(pthread_key_t k) { return pthread_getspecific_v2_2_5(k); }
int __wrap_pthread_setspecific(pthread_key_t k, const void *v) { return pthread_setspecific_v2_2_5(k, v); }
int __wrap_fstat64(int fd, struct stat64 *st) { return __fxstat64_v2_2_5(1, fd, st); }

/* n random bytes from /dev/urandom; 0, or -1 with errno set */
static int urandom(void *buf, size_t n) {
    int fd = open("/dev/urandom", O_RDONLY | O_CLOEXEC);
    if (fd < 0) return -1;
    size_t got = 0;
    while (got < n) {
        ssize_t r = read(fd, (char *)buf + got, n - got);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) {
            close(fd);
            errno = EIO;
            return -1;
        }
        got += (size_t)r;
    }
    close(fd);
    return 0;
}

int __wrap_getentropy(void *buf, size_t n) {
    if (n > 256) {  /* getentropy's limit */
        errno = EIO;
        return -1;
    }
    return urandom(buf, n);
}

unsigned int __wrap_arc4random(void) {
    unsigned int r;
    if (urandom(&r, sizeof r) != 0) abort();  /* as glibc's arc4random: it cannot fail */
    return r;
}
