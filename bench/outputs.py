"""Output locations checked before any work, and output sets written as a whole.

Every writing command checks its ``--out`` first (:func:`check_dir`,
:func:`check_file`): a file where a directory is wanted, a directory where a
file is wanted, a read-only place, a full disk or any other OSError becomes
one :class:`OutputError` naming the path (exit status 2), before anything is
computed.

:class:`OutputSet` writes several files that belong together (a trace, its
sidecar, the withheld effects) so that a reader sees all of them or none:
they are written into a staging folder inside the destination (same file
system: no EXDEV), then renamed into place with the *commit file* (the trace)
last, after removing the old set commit-file first.  A set exists if and only
if its commit file exists; leftovers of a killed write (a staging folder, or
members without their commit file) are removed the next time a set of that
name is written.  One writer at a time: an OutputSet holds a lock on its set
(``flock`` on ``.NAME.lock`` beside it, released by the kernel if the
process dies) from the moment it is entered -- commands enter it before they
compute -- to the commit; a second writer of the same set is refused with one
line naming the holder, instead of mixing its files with the first one's.

:func:`check_dir` probes with a file ``.probe-PID-*.tmp``; probe files of
processes that are gone (killed while probing) are removed by later checks.
"""
from __future__ import annotations

import errno
import os
import shutil
import tempfile
import time as _time
from pathlib import Path

from hydroservo.errors import BenchError

__all__ = ["OutputError", "check_dir", "check_file", "OutputSet", "describe_oserror"]

#: Bytes written by the probe that a destination takes data (finds a full disk early).
PROBE_BYTES = 64 * 1024


class OutputError(BenchError):
    """An output location that cannot be written."""


def describe_oserror(exc: OSError) -> str:
    """A short reason for an OSError ("read-only file system", "no space left on device").

    Parameters
    ----------
    exc : OSError
        The error.

    Returns
    -------
    str
        Its strerror in lower case, or its text.
    """
    if exc.errno == errno.EXDEV:
        return "on another file system than its staging folder"
    return (exc.strerror or str(exc)).lower()


#: Seconds after which a probe file whose process cannot be told is a leftover.
PROBE_STALE_S = 60.0


def _clean_probes(d: Path) -> None:
    """Remove the probe files of processes that are gone (a kill during a probe)."""
    try:
        probes = list(d.glob(".probe-*.tmp"))
    except OSError:
        return
    for f in probes:
        pid = f.name[len(".probe-"):].split("-", 1)[0]
        if pid.isdigit():
            if int(pid) == os.getpid() or _alive(int(pid)):
                continue
        else:   # a probe name without its process id (older versions)
            try:
                if _time.time() - f.stat().st_mtime < PROBE_STALE_S:
                    continue
            except OSError:
                continue
        try:
            f.unlink()
        except OSError:
            pass


def _probe(d: Path) -> None:
    _clean_probes(d)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=f".probe-{os.getpid()}-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(b"\0" * PROBE_BYTES)
            fh.flush()
            os.fsync(fh.fileno())
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def check_dir(path: str | Path, what: str = "--out", create: bool = True) -> Path:
    """Check that ``path`` is (or can become) a writable directory, or raise OutputError.

    Parameters
    ----------
    path : str or Path
        The output directory.
    what : str
        How the message names the location (e.g. ``--out``).
    create : bool
        Make the directory now; otherwise only check that it could be made
        (the nearest existing folder above it takes files), so that a
        command refused later leaves nothing behind.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {path}: is a file, not a directory")
    try:
        if create:
            path.mkdir(parents=True, exist_ok=True)
            _probe(path)
        else:
            base = path
            while not base.exists() and base != base.parent:
                base = base.parent
            if not base.is_dir():
                raise OutputError(f"{what} {path}: {base} is a file, not a directory")
            _probe(base)
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot write there ({describe_oserror(exc)})") from None
    return path


def check_file(path: str | Path, what: str = "--out") -> Path:
    """Check that the file ``path`` can be written, creating nothing.

    Parameters
    ----------
    path : str or Path
        The output file.
    what : str
        How the message names the location.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {path}: is a directory, not a file")
    check_dir(path.parent if str(path.parent) else Path("."), what=what, create=False)
    return path


class OutputSet:
    """Files written together into ``directory``: all appear, or none.

    Parameters
    ----------
    directory : str or Path
        Destination (checked with :func:`check_dir`).
    names : sequence of str
        File names of the set; the LAST one is the commit file.
    stale : sequence of str
        Files of an older set of this name that the new set does not have
        (removed with the old set).

    Use::

        with OutputSet(out, ["a.effects.json", "a.json", "a.csv"]) as s:
            write_trace(s.path("a.csv"), ...)      # write into the staging folder
            ...
        # on a clean exit the set is renamed into place; on an error nothing changes
    """

    def __init__(self, directory: str | Path, names: list[str], stale: tuple = ()) -> None:
        self._made = _missing_parts(Path(directory))   # removed again if nothing is written
        self.directory = check_dir(directory)
        self.names = list(names)
        self.stale = [n for n in stale if n not in self.names]
        self.stage: Path | None = None
        self._lock_fd: int | None = None

    @property
    def lock_path(self) -> Path:
        """The lock file of the set (``.COMMIT.lock`` in the destination)."""
        return self.directory / f".{self.names[-1]}.lock"

    def _lock(self) -> None:
        """Hold the set's lock, or raise OutputError naming the run that holds it."""
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return
        path = self.lock_path
        while True:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise OutputError(f"{self.directory}: cannot write there "
                                  f"({describe_oserror(exc)})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
                os.close(fd)
                raise OutputError(f"{self.directory}: {self.names[-1]} and the files that go "
                                  f"with it are being written by another run (process "
                                  f"{holder}); wait for it to end, or write elsewhere") from None
            try:   # the last holder removes the file: a lock on a removed file is no lock
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            try:
                self.lock_path.unlink()
            except OSError:
                pass
            os.close(self._lock_fd)
            self._lock_fd = None

    def path(self, name: str) -> Path:
        """Where to write member ``name`` now (inside the staging folder)."""
        if name not in self.names:
            raise ValueError(f"{name} is not a member of this output set")
        return self.stage / name

    def final(self, name: str) -> Path:
        """Where member ``name`` will be once committed."""
        return self.directory / name

    def _clean_leftovers(self) -> None:
        commit = self.directory / self.names[-1]
        if not commit.exists():
            for n in self.names[:-1] + self.stale:
                try:
                    (self.directory / n).unlink()
                except FileNotFoundError:
                    pass
        prefix = f".set-{self.names[-1]}-"
        for d in self.directory.glob(prefix + "*"):
            pid = d.name[len(prefix):].split("-", 1)[0]
            if pid.isdigit() and _alive(int(pid)) and int(pid) != os.getpid():
                continue
            shutil.rmtree(d, ignore_errors=True)

    def __enter__(self) -> OutputSet:
        self._lock()
        try:
            self._clean_leftovers()
            self.stage = Path(tempfile.mkdtemp(dir=self.directory,
                                               prefix=f".set-{self.names[-1]}-{os.getpid()}-"))
        except BaseException:
            self._unlock()
            raise
        return self

    def commit(self) -> list[Path]:
        """Rename the staged members into place (commit file last); return the final paths."""
        for n in self.names:
            if not (self.stage / n).is_file():
                raise RuntimeError(f"output set member {n} was not written")
        try:
            # the old set disappears commit-file first, then the new appears commit-file last
            for n in [self.names[-1]] + self.names[:-1] + self.stale:
                try:
                    (self.directory / n).unlink()
                except FileNotFoundError:
                    pass
            for n in self.names:
                os.replace(self.stage / n, self.directory / n)
            _fsync_dir(self.directory)
        except OSError as exc:
            raise OutputError(f"{self.directory}: cannot write the output "
                              f"({describe_oserror(exc)})") from None
        return [self.directory / n for n in self.names]

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self.commit()
            elif issubclass(exc_type, OSError):
                # a full disk or a vanished folder while writing: one line naming the
                # destination, and nothing of the new set is visible
                raise OutputError(f"{self.directory}: cannot write {self.names[-1]} and the files "
                                  f"that go with it ({describe_oserror(exc)}); nothing was "
                                  f"written") from None
        finally:
            if self.stage is not None:
                shutil.rmtree(self.stage, ignore_errors=True)
            self._unlock()
            if exc_type is not None:
                for d in self._made:   # the folders made for a set that was not written
                    try:
                        d.rmdir()
                    except OSError:
                        break


def _missing_parts(path: Path) -> list[Path]:
    """The folders of ``path`` that do not exist yet, deepest first."""
    out = []
    while not path.exists() and path != path.parent:
        out.append(path)
        path = path.parent
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
