"""A long compiled run in a child process, so that SIGINT and SIGTERM stop it at once.

The compiled kernels (numba, :mod:`hydroservo.closed_loop`) hold the
interpreter for the whole call: a Ctrl-C waits until the run has finished,
minutes for a long one.  :func:`call_in_child` forks, runs the call in the
child and sends its result back through a pipe (pickled); the parent waits
in an interruptible read, and on SIGINT or SIGTERM (a KeyboardInterrupt,
:mod:`bench.progress`) kills the child and raises at once.  The child
takes the default action on both signals (it ends: nothing of it is left).
Short runs are not worth a fork: callers use it above
:data:`CHILD_SAMPLES` samples.  Where there is no ``os.fork`` the call
runs here.
"""
from __future__ import annotations

import os
import pickle
import signal

__all__ = ["CHILD_SAMPLES", "call_in_child"]

#: Samples above which a compiled run goes to a child process (about a second of work).
CHILD_SAMPLES = 100_000


def call_in_child(fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, computed in a forked child process.

    Parameters
    ----------
    fn : callable
        The work; its result must pickle.
    *args, **kwargs
        Its arguments (the child sees them as they are: it is a fork).

    Returns
    -------
    object
        What ``fn`` returned; what it raised is raised here.
    """
    if not hasattr(os, "fork"):  # pragma: no cover - not POSIX
        return fn(*args, **kwargs)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: compute, send, leave without running the parent's cleanup
        code = 0
        try:
            os.close(r)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            try:
                out = (True, fn(*args, **kwargs))
            except BaseException as exc:  # noqa: BLE001 - sent to the parent
                out = (False, exc)
            with os.fdopen(w, "wb") as fh:
                try:
                    pickle.dump(out, fh, protocol=pickle.HIGHEST_PROTOCOL)
                except Exception as exc:  # noqa: BLE001 - an unpicklable result or error
                    pickle.dump((False, RuntimeError(f"{type(exc).__name__}: {exc}")), fh)
        except BaseException:  # noqa: BLE001
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    try:
        with os.fdopen(r, "rb") as fh:
            ok, value = pickle.load(fh)
    except EOFError:
        _, status = os.waitpid(pid, 0)
        from bench.progress import Terminated, check_interrupt
        check_interrupt()            # the child died of the signal this process got too
        if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM:
            raise Terminated() from None
        if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGINT:
            raise KeyboardInterrupt() from None
        raise RuntimeError(f"the computing child process ended without a result "
                           f"(wait status {status})") from None
    except BaseException:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(pid, 0)
        raise
    os.waitpid(pid, 0)
    if not ok:
        raise value
    return value
