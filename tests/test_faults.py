"""Fault injection: kill -9, full disk, read-only and cross-file-system destinations.

Read as a list (issue 17):

1. kill -9 at a random point of every writing command -- ``record``,
   ``identify``, ``diagnose``, ``sweep``, ``paper``, ``reference
   --regenerate`` -- and then every output set is complete and consistent,
   or absent (:data:`TARGETS`, each with its own ``check``).  Half the kills
   fall anywhere in the run, half shortly after the command first touches
   its destination (its write phase).  CI runs each :data:`CI_TRIES` times
   on short inputs; ``python tools/fault_injection.py`` runs each 20 times
   and prints tries / survived / lost.
2. A full disk (a small tmpfs): one line naming the destination, exit 2,
   nothing of the set visible; and the same with ENOSPC simulated in
   process (no mount needed).
3. A read-only destination (a tmpfs remounted read-only): one line naming
   it, exit 2, before any computing.
4. A destination that is a mount point (another file system than its
   parent): written without EXDEV.

The HIL faults are in tests/test_hil.py / test_dcp*.py.
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: tries per command in CI (tools/fault_injection.py: 20)
CI_TRIES = int(os.environ.get("FAULT_TRIES", "3"))
SEED = int(os.environ.get("FAULT_SEED", "17"))

SWEEP_SPEC = """
[sweep]
name = "faults"
scenarios = ["position_sine_4hz"]
metrics = ["rms_error"]
duration = 0.3
chunk = 1
levels = [-0.1, 0.1]
[[parameter]]
target = "model.mass"
[[parameter]]
target = "model.c"
"""
SWEEP_CASES = 5


def bench_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "bench", *map(str, args)]


def run_bench(*args, timeout=300, env=None):
    r = subprocess.run(bench_cmd(*args), cwd=ROOT, capture_output=True, text=True,
                       timeout=timeout, env=env)
    return r.returncode, r.stdout, r.stderr


def sha256(path: Path) -> str:
    import hashlib
    return hashlib.sha256(path.read_bytes()).hexdigest()


def visible(d: Path) -> set[str]:
    return {p.name for p in d.iterdir() if not p.name.startswith(".")} if d.is_dir() else set()


# --- invariants, one per command ------------------------------------------------------

def check_record(out: Path) -> str | None:
    """check.csv present => check.json and check.effects.json present, all tied by the CSV's SHA-256."""
    from bench.traces import read_trace
    csv, side, eff = out / "check.csv", out / "check.json", out / "check.effects.json"
    if not csv.exists():
        return None     # the set is absent (a member without its CSV is a leftover, see below)
    if not (side.exists() and eff.exists()):
        return f"trace without {'sidecar' if not side.exists() else 'effects'}"
    digest = sha256(csv)
    if json.loads(side.read_text())["trace_sha256"] != digest:
        return "sidecar of another trace"
    if json.loads(eff.read_text())["trace_sha256"] != digest:
        return "effects.json of another trace (issue 17, defect 6)"
    read_trace(csv)
    return None


def check_identify(out: Path) -> str | None:
    """identified.toml present => loadable, and its friction table is there with the SHA-256 it names."""
    from hydroservo.rig import load_rig
    rig, fric = out / "identified.toml", out / "identified.friction.csv"
    if not rig.exists():
        return None
    text = rig.read_text()
    load_rig(rig)
    m = re.search(r"friction table: \S+ \(sha256 (\w+)\)", text)
    if m is None:       # a rig identified from sine sweeps only: no table may be beside it
        return "a friction table of another run beside the rig" if fric.exists() else None
    if not fric.exists() or sha256(fric) != m.group(1):
        return "friction table missing or of another run"
    return None


def check_sweep(out: Path) -> str | None:
    """results.csv well formed (a cut last line allowed); report.md => every case and figure there."""
    import bench.sweep as sw
    res = out / "results.csv"
    if not res.exists():
        return None if not (out / "report.md").exists() else "report without results"
    spec = sw.load_spec(out / "spec.toml") if (out / "spec.toml").exists() else None
    if spec is None:
        return "results.csv without spec.toml"
    rows = sw.read_results(res, spec.columns)
    ids = [r["case_id"] for r in rows]
    if len(ids) != len(set(ids)):
        return "a case twice in results.csv"
    if (out / "report.md").exists():
        if len(rows) != SWEEP_CASES:
            return f"report.md with {len(rows)}/{SWEEP_CASES} cases"
        for name in re.findall(r"\]\(([^)]+)\)", (out / "report.md").read_text()):
            if not (out / name).is_file():
                return f"report.md names {name}, which is missing"
    return None


def check_diagnose(out: Path) -> str | None:
    """DIR present => diagnosis.json parses, report.html there with every image it shows."""
    if not out.exists():
        return None
    if not visible(out):
        return "empty output folder"
    dj, html = out / "diagnosis.json", out / "report.html"
    if not (dj.exists() and html.exists()):
        return f"incomplete folder: {sorted(visible(out))}"
    json.loads(dj.read_text())
    for src in re.findall(r'<img[^>]+src="([^"]+)"', html.read_text()):
        if not src.startswith("data:") and not (out / src).is_file():
            return f"report.html shows {src}, which is missing"
    return None


def check_paper(out: Path) -> str | None:
    """DIR present => index.html there with every image it shows; results.json parses if there."""
    if not out.exists():
        return None
    if not visible(out):
        return "empty output folder"
    html = out / "index.html"
    if not html.exists():
        return f"folder without index.html: {sorted(visible(out))[:5]}"
    for src in re.findall(r'<img[^>]+src="([^"]+)"', html.read_text()):
        if not src.startswith("data:") and not (out / src).is_file():
            return f"index.html shows {src}, which is missing"
    if (out / "results.json").exists():
        json.loads((out / "results.json").read_text())
    return None


REF = "force_sine_20hz"


def check_reference(out: Path) -> str | None:
    """The reference's csv, json and opt all present and agreeing (rows, stop time), or all absent."""
    files = [out / f"{REF}_ref.{e}" for e in ("csv", "json", "opt")]
    there = [f.exists() for f in files]
    if not any(there):
        return None
    if not all(there):
        return f"incomplete reference: {[f.name for f, t in zip(files, there) if t]}"
    meta = json.loads(files[1].read_text())
    rows = files[0].read_text().count("\n") - 1
    if rows != meta["samples"]:
        return f"csv has {rows} rows, json says {meta['samples']}"
    opt = dict(line.split(",", 1) for line in files[2].read_text().splitlines() if "," in line)
    stop = float(opt["StopTime"])
    if abs(stop - (meta["samples"] - 1) * meta["step_size"]) > 1e-9:
        return "opt file of another run"
    return None


# --- the commands -----------------------------------------------------------------------

@dataclass
class Target:
    """A writing command, its destination, its invariant and how long its write phase is."""

    name: str
    argv: Callable[[Path, Path], list]     # (inputs, destination) -> arguments of python -m bench
    dest: Callable[[Path], Path]           # work dir -> the output set's folder
    check: Callable[[Path], str | None]
    typical: float                         # s, a run on this machine (kills fall in [0, typical])
    write_phase: float                     # s after the destination first changes
    recover: Callable[[Path, Path], list] | None = None   # arguments that complete/redo the set


TARGETS = {
    "record": Target("record", lambda i, d: ["record", "check", "--effects", "leakage", "--seed", "3",
                                             "--out", d],
                     lambda w: w / "rec", check_record, 2.0, 0.1,
                     recover=lambda i, d: ["record", "check", "--seed", "4", "--out", d]),
    "identify": Target("identify", lambda i, d: ["identify", i / "open_loop_sweep.csv",
                                                 *sorted(i.glob("const_*.csv")), "--out", d],
                       lambda w: w / "ident", check_identify, 2.5, 0.1),
    "sweep": Target("sweep", lambda i, d: ["sweep", i / "faults.toml", "--in-process", "--out", d],
                    lambda w: w / "sweep", check_sweep, 4.5, 3.0,
                    recover=lambda i, d: ["sweep", i / "faults.toml", "--in-process", "--resume",
                                          "--out", d]),
    "diagnose": Target("diagnose", lambda i, d: ["diagnose", i / "leaky.csv", "--out", d],
                       lambda w: w / "diag", check_diagnose, 6.0, 1.0),
    "paper": Target("paper", lambda i, d: ["paper", "--quick", "--no-fmu-check", "--out", d],
                    lambda w: w / "paper", check_paper, 12.0, 1.0),
    "reference": Target("reference", lambda i, d: ["reference", "--regenerate", "--only", REF,
                                                   "--dir", d],
                        lambda w: w / "refs", check_reference, 4.0, 0.5),
}


def make_inputs(d: Path) -> Path:
    """Short inputs shared by the tries: traces, a sweep spec, a stored reference."""
    d.mkdir(parents=True, exist_ok=True)
    if (d / "done").exists():
        return d
    from bench.cli import main
    for args in (["record", "open_loop_sweep", "-q", "--out", d],
                 ["record", "check", "--effects", "leakage", "--seed", "2", "-q", "--out", d / "leaky"]):
        with contextlib.redirect_stdout(None):
            assert main([str(a) for a in args]) == 0
    shutil.copy(d / "leaky" / "check.csv", d / "leaky.csv")
    from hydroservo.rig import nominal_rig

    from bench.benchmarks.identification_bench import emulator, friction_records
    from bench.recording import record_columns
    from bench.traces import write_trace
    emu = emulator(nominal_rig(), noisy=True, seed=5)
    for u, rec in friction_records(emu, levels=(0.08, 0.3), t_max=1.5):
        write_trace(d / f"const_{u:+g}.csv", record_columns(rec))
    (d / "faults.toml").write_text(SWEEP_SPEC, encoding="utf-8")
    refs = d / "refs"
    refs.mkdir(exist_ok=True)
    for f in (ROOT / "bench" / "verify" / "references").glob(f"{REF}_ref.*"):
        shutil.copy(f, refs / f.name)
    (d / "done").write_text("")
    return d


def _snapshot(dest: Path):
    if not dest.exists():
        return None
    out = {}
    for e in os.scandir(dest):
        with contextlib.suppress(FileNotFoundError):
            out[e.name] = e.stat().st_mtime_ns
    return out


def kill_once(t: Target, inputs: Path, work: Path, rng: random.Random, triggered: bool) -> str:
    """Start the command, SIGKILL it at a random point; return 'killed' or 'finished'."""
    dest = t.dest(work)
    proc = subprocess.Popen(bench_cmd(*t.argv(inputs, dest)), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    start = time.monotonic()
    if triggered:
        before = _snapshot(dest)
        deadline = start + 10 * t.typical
        while proc.poll() is None and _snapshot(dest) == before and time.monotonic() < deadline:
            time.sleep(0.005)
        delay = rng.uniform(0.0, t.write_phase)
    else:
        delay = rng.uniform(0.2, t.typical)
    try:
        proc.wait(timeout=delay)
        return "finished"
    except subprocess.TimeoutExpired:
        pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)   # the command and any worker it started
    proc.wait(timeout=30)
    return "killed"


def campaign(name: str, tries: int, base: Path, seed: int = SEED) -> dict:
    """``tries`` kills of one command on one destination; counts and the first violations."""
    t = TARGETS[name]
    inputs = make_inputs(base / "inputs")
    work = base / f"work_{name}"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    if name == "reference":
        shutil.copytree(inputs / "refs", t.dest(work))
    if name in ("record", "identify"):      # an older, different set is there to be replaced
        older = (t.recover(inputs, t.dest(work)) if name == "record" else
                 ["identify", inputs / "open_loop_sweep.csv", "--out", t.dest(work)])
        code, _, err = run_bench(*older)
        assert code == 0, err
    rng = random.Random(f"{seed}-{name}")
    counts = {"tries": 0, "killed": 0, "finished": 0, "survived": 0, "lost": 0}
    problems = []
    for k in range(tries):
        if name in ("diagnose", "paper", "sweep"):      # a fresh destination each time
            shutil.rmtree(t.dest(work), ignore_errors=True)
        how = kill_once(t, inputs, work, rng, triggered=bool(k % 2))
        counts["tries"] += 1
        counts[how] += 1
        try:
            problem = t.check(t.dest(work))
        except Exception as exc:  # noqa: BLE001 - an unreadable file is a lost set too
            problem = f"{type(exc).__name__}: {exc}"
        if problem is None:
            counts["survived"] += 1
        else:
            counts["lost"] += 1
            problems.append(f"try {k} ({how}): {problem}")
    # a later run (the recovery run of a resumable command, else the command again) must
    # complete the set and leave nothing of the killed ones: no staging folder, no lock,
    # no probe file (.probe-PID-*.tmp of a kill during check_dir), no temporary folder
    if name in ("diagnose", "paper", "sweep") and t.recover is None:
        shutil.rmtree(t.dest(work), ignore_errors=True)
    again = t.recover(inputs, t.dest(work)) if t.recover is not None else t.argv(inputs, t.dest(work))
    code, _, err = run_bench(*again)
    if code != 0 or t.check(t.dest(work)) is not None:
        problems.append(f"the run after the kills failed: {err.strip()[-300:]}")
    leftovers = [p.name for d in (t.dest(work), t.dest(work).parent) if d.is_dir()
                 for p in d.iterdir() if p.name.startswith(".")]
    if leftovers:
        problems.append(f"leftovers after the run that followed the kills: {leftovers}")
    counts["problems"] = problems
    return counts


@pytest.mark.slow
@pytest.mark.parametrize("name", ["record", "identify", "sweep", "reference", "diagnose"])
def test_kill_9_leaves_complete_sets_or_none(name, tmp_path_factory):
    base = tmp_path_factory.getbasetemp() / "faults"
    res = campaign(name, CI_TRIES, base)
    assert res["lost"] == 0 and not res["problems"], res


@pytest.mark.slow
def test_kill_9_paper(tmp_path_factory):
    """The paper run is 10-30 s even with --quick: one try in CI, in its write phase."""
    base = tmp_path_factory.getbasetemp() / "faults"
    t = TARGETS["paper"]
    inputs = make_inputs(base / "inputs")
    work = base / "work_paper"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    kill_once(t, inputs, work, random.Random(SEED), triggered=True)
    assert check_paper(t.dest(work)) is None


# --- full disk, read-only, another file system -------------------------------------------

@contextlib.contextmanager
def tmpfs(path: Path, size: str, readonly: bool = False):
    """A small tmpfs at ``path`` (root only); skips the test where mounting is not allowed."""
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()})")
    try:
        if readonly:
            subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True)
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def test_full_disk_record_is_one_line_and_leaves_nothing(tmp_path):
    with tmpfs(tmp_path / "full", "160k") as mnt:           # the probe fits, the trace does not
        code, out, err = run_bench("record", "check", "--out", mnt)
        line = one_line(err)
        assert code == 2 and str(mnt) in line and "no space left on device" in line, err
        assert visible(mnt) == set() and list(mnt.iterdir()) == []


def test_disk_full_already_is_refused_before_computing(tmp_path, inputs):
    with tmpfs(tmp_path / "full", "16k") as mnt:             # not even the 64 KiB probe fits
        for args in (["record", "check", "--out", mnt],
                     ["identify", inputs / "open_loop_sweep.csv", "--out", mnt],
                     ["sweep", inputs / "faults.toml", "--in-process", "--out", mnt / "s"],
                     ["plot", inputs / "leaky.csv", "--out", mnt]):
            code, out, err = run_bench(*args)
            line = one_line(err)
            assert code == 2 and str(mnt) in line and "no space left on device" in line, (args, err)
            assert "cannot write there" in line        # the up-front check, not a late failure


def test_read_only_destination(tmp_path, inputs):
    with tmpfs(tmp_path / "ro", "1m", readonly=True) as mnt:
        for args in (["record", "check", "--out", mnt],
                     ["identify", inputs / "open_loop_sweep.csv", "--out", mnt],
                     ["sweep", inputs / "faults.toml", "--in-process", "--out", mnt / "s"],
                     ["plot", inputs / "leaky.csv", "--out", mnt / "f.png"]):
            code, out, err = run_bench(*args)
            line = one_line(err)
            assert code == 2 and str(mnt) in line and "read-only file system" in line, (args, err)


def test_destination_on_another_file_system(tmp_path, inputs):
    """--out a mount point: staging happens inside the destination, so no EXDEV."""
    with tmpfs(tmp_path / "mnt", "8m") as mnt:
        code, out, err = run_bench("record", "check", "--out", mnt)
        assert code == 0, err
        assert check_record(mnt) is None and visible(mnt) == {"check.csv", "check.json",
                                                              "check.effects.json"}
        code, out, err = run_bench("identify", inputs / "open_loop_sweep.csv", "--out", mnt)
        assert code == 0 and (mnt / "identified.toml").is_file(), err
        tomllib.loads((mnt / "identified.toml").read_text())


def test_enospc_in_process_leaves_the_old_set(tmp_path, monkeypatch, capsys):
    """ENOSPC while the new set is written: one line, the previous set stays whole."""
    from bench.cli import main
    assert main(["record", "check", "--seed", "1", "--out", str(tmp_path)]) == 0
    before = {n: sha256(tmp_path / n) for n in visible(tmp_path)}
    capsys.readouterr()
    real = os.fsync
    calls = []

    def full(fd):
        calls.append(fd)
        if "/.set-" in os.readlink(f"/proc/self/fd/{fd}"):   # the probe passes, the new set does not fit
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd)

    monkeypatch.setattr(os, "fsync", full)
    assert main(["record", "check", "--seed", "2", "--out", str(tmp_path)]) == 2
    monkeypatch.undo()
    assert calls
    line = one_line(capsys.readouterr().err)
    assert str(tmp_path) in line and "no space left on device" in line and "nothing was written" in line
    assert {n: sha256(tmp_path / n) for n in visible(tmp_path)} == before
    assert check_record(tmp_path) is None
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_leftovers_of_a_killed_record_are_cleaned(tmp_path):
    """A member without its trace, and a staging folder of a dead process, go at the next record."""
    (tmp_path / "check.effects.json").write_text("{}")
    stage = tmp_path / ".set-check.csv-999999999-abc"
    stage.mkdir()
    (stage / "check.csv").write_text("half")
    code, out, err = run_bench("record", "check", "--out", tmp_path)
    assert code == 0, err
    assert check_record(tmp_path) is None and not stage.exists()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return make_inputs(tmp_path_factory.getbasetemp() / "faults" / "inputs")
