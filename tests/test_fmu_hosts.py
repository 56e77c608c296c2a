"""The FMUs in third-party C hosts with nothing but the FMU and a plain Python (issue 12).

fmusim (the Modelica Association's reference importer) and two fmi4c hosts
run the FMUs under ``env -i PATH=/usr/bin:/bin``: no LD_PRELOAD, no
PYTHONPATH, Debian's /usr/bin/python3 (no numpy, no numba, no pythonfmu).
The status shim finds and starts libpython itself; every result is compared
with fmpy in the development environment (numpy and numba).
"""
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import time
import zipfile
from pathlib import Path

import pytest
from interop import tool

pytestmark = [pytest.mark.fmu, pytest.mark.interop]

ROOT = Path(__file__).resolve().parents[1]
H = 0.002
CLEAN = {"PATH": "/usr/bin:/bin"}
CS_MODELS = ["HydraulicPlant", "HydraulicRig", "NonlinearController", "LinearController",
             "Trajectory", "HydraulicPlant3"]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """Every FMU, freshly built (fmubuild, in a child process)."""
    import fmubuild
    out = tmp_path_factory.mktemp("fmus_hosts")
    problems = fmubuild.build(out=out, quiet=True)
    assert all(not p for p in problems.values()), problems
    return {m: out / f"{m}.fmu" for m in problems}


def _debian_python():
    if not Path("/usr/bin/python3").exists():
        pytest.fail("these tests need /usr/bin/python3 with its libpython (Debian: python3, libpython3-dev)")


def _inputs(model, n):
    """Input columns of a model: smooth signals on the 2 ms grid."""
    t = [k * H for k in range(n + 1)]
    s = [math.sin(2 * math.pi * 2 * tk) for tk in t]
    c = [math.cos(2 * math.pi * 3 * tk) for tk in t]
    if model.startswith("HydraulicPlant") or model == "HydraulicRig":
        return {"u": [0.3 * a + 0.05 * b for a, b in zip(s, c)]}
    if model == "NonlinearController":
        return {"x": [0.61 + 0.01 * a for a in s], "p1": [3.2e6 + 2e5 * b for b in c],
                "p2": [4.4e6 - 1e5 * a for a in s], "x_ref": [0.61 + 0.02 * a for a in s],
                "v_ref": [0.02 * 4 * math.pi * b for b in c], "a_ref": [0.0] * (n + 1),
                "j_ref": [0.0] * (n + 1), "F_ref": [0.0] * (n + 1), "F_ref_dot": [0.0] * (n + 1)}
    if model == "LinearController":
        return {"x": [0.61 + 0.01 * a for a in s], "x_ref": [0.61 + 0.02 * b for b in c],
                "v_ref": [0.0] * (n + 1), "u_ref": [0.01 * a for a in s]}
    return {}


def _write_input(path, model, n):
    cols = _inputs(model, n)
    if not cols:
        return None
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", *cols])
        for k in range(n + 1):
            w.writerow([repr(k * H)] + [repr(cols[c][k]) for c in cols])
    return path


def _read_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    head = [h.strip().strip('"') for h in rows[0]]
    return {h: [float(r[i]) for r in rows[1:]] for i, h in enumerate(head)}


def _fmpy_run(fmu, inp, stop, out_json, extra_env=None):
    """fmpy.simulate_fmu in a fresh process (the development environment)."""
    code = textwrap.dedent(f"""
        import json, numpy as np, fmpy
        from fmpy import read_model_description
        md = read_model_description({str(fmu)!r})
        outs = [v.name for v in md.modelVariables if v.causality == "output"]
        kw = {{}}
        inp = {str(inp) if inp else ''!r}
        if inp:
            d = np.genfromtxt(inp, delimiter=",", names=True)
            kw["input"] = d
        r = fmpy.simulate_fmu({str(fmu)!r}, stop_time={stop!r}, output_interval={H!r},
                              output=outs, **kw)
        json.dump({{n: r[n].tolist() for n in r.dtype.names}}, open({str(out_json)!r}, "w"))
    """)
    env = dict(os.environ, **(extra_env or {}))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(Path(out_json).read_text())


def _fmusim(fmu, out_csv, stop, inp=None, env=None, interface="cs", extra=()):
    cmd = [str(tool("fmusim")), "--interface-type", interface, "--stop-time", repr(stop),
           "--output-interval", repr(H), "--output-file", str(out_csv), *extra]
    if inp:
        cmd += ["--input-file", str(inp)]
    cmd.append(str(fmu))
    return subprocess.run(cmd, capture_output=True, text=True, env=CLEAN if env is None else env,
                          timeout=600)


def _max_rel(a, b):
    """max |a - b| / max(range of b, max |b|, 1e-300)."""
    scale = max(max(b) - min(b), max(abs(x) for x in b), 1e-300)
    return max(abs(x - y) for x, y in zip(a, b)) / scale


# --- fmusim, co-simulation, every FMU against fmpy ------------------------------------------
@pytest.mark.parametrize("model", CS_MODELS)
def test_fmusim_cs_with_a_plain_debian_python_equals_fmpy(fmus, model, tmp_path):
    """Issue 12 items 1-3: without LD_PRELOAD, PYTHONPATH, numpy or pythonfmu on the host."""
    _debian_python()
    n, stop = 500, 500 * H
    inp = _write_input(tmp_path / "in.csv", model, n)
    proc = _fmusim(fmus[model], tmp_path / "out.csv", stop, inp)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = _read_csv(tmp_path / "out.csv")
    ref = _fmpy_run(fmus[model], inp, stop, tmp_path / "ref.json")
    outputs = [k for k in ref if k != "time"]
    assert outputs
    for name in outputs:
        assert name in got, (name, list(got))
        # fmusim may write an extra row at an event; compare on the 2 ms grid
        g = {round(t / H): v for t, v in zip(got["time"], got[name])}
        r = {round(t / H): v for t, v in zip(ref["time"], ref[name])}
        common = sorted(set(g) & set(r))
        assert len(common) >= n, (name, len(common))
        a, b = [g[k] for k in common], [r[k] for k in common]
        print(f"{model}.{name}: max relative difference fmusim - fmpy {_max_rel(a, b):.3g}")
        assert _max_rel(a, b) <= 1e-9, (model, name, _max_rel(a, b))


# --- fmi4c hosts -------------------------------------------------------------------------------
def _host_values(stdout):
    line = next(li for li in stdout.splitlines() if li.startswith("t=2.000"))
    return {k: float(v) for k, v in (kv.split("=") for kv in line.split()[1:])}


@pytest.mark.parametrize("host, model", [("host", "HydraulicPlant"), ("host3", "HydraulicPlant3")])
def test_fmi4c_hosts_with_a_plain_debian_python(fmus, host, model, tmp_path):
    """The fmi4c hosts step the plant 1000 x 2 ms with u = 0.1 sin(2 pi 2 t_k) held."""
    _debian_python()
    proc = subprocess.run([str(tool(host)), str(fmus[model])], capture_output=True, text=True,
                          env=CLEAN, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = _host_values(proc.stdout)
    with open(tmp_path / "u.csv", "w") as f:
        f.write("time,u\n")
        for k in range(1001):
            f.write(f"{k * H!r},{0.1 * math.sin(2 * math.pi * 2 * (k * H))!r}\n")
    ref = _fmpy_run(fmus[model], tmp_path / "u.csv", 2.0, tmp_path / "ref.json")
    for name in ("x", "v", "p1", "p2"):
        want = ref[name][-1]
        assert abs(got[name] - want) <= 1e-12 * max(abs(want), 1.0), (name, got[name], want)


# --- failures are statuses with messages, never crashes -----------------------------------------
def test_no_libpython_is_an_error_naming_where_it_looked(fmus, tmp_path):
    """No Python anywhere: fmi2Error / fmi3Error and the list of places tried (was: fatal
    'undefined symbol: _Py_NoneStruct', and a segfault in fmi4c)."""
    bin_dir = tmp_path / "bin"          # unzip for fmi4c, and no python3
    bin_dir.mkdir()
    (bin_dir / "unzip").symlink_to(shutil.which("unzip") or "/usr/bin/unzip")
    env = {"PATH": str(bin_dir), "HYDROSERVO_LIBPYTHON": str(tmp_path / "libpython3.11.so"),
           "HYDROSERVO_LIBPYTHON_FOLDERS": str(tmp_path / "nolib")}
    for model in ("HydraulicPlant", "HydraulicPlant3"):
        proc = _fmusim(fmus[model], tmp_path / "o.csv", 0.1, env=env)
        text = proc.stdout + proc.stderr
        assert proc.returncode > 0, (proc.returncode, text)   # an error exit, not a signal
        assert "no Python found" in text, text
        for where in (str(tmp_path / "libpython3.11.so"), "python3 on PATH", str(tmp_path / "nolib")):
            assert where in text, (where, text)
    for host, model in (("host", "HydraulicPlant"), ("host3", "HydraulicPlant3")):
        proc = subprocess.run([str(tool(host)), str(fmus[model])], capture_output=True, text=True,
                              env=env, timeout=120)
        assert proc.returncode > 0, (host, proc.returncode, proc.stdout + proc.stderr)
        assert "no Python found" in proc.stdout + proc.stderr


def _broken_copy(fmu, tmp_path):
    """The FMU with a script that raises at import: pythonfmu cannot instantiate it."""
    out = tmp_path / fmu.name
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == f"resources/{fmu.stem}.py":
                data = b"raise RuntimeError('broken on purpose')\n"
            zout.writestr(item, data)
    return out


@pytest.mark.parametrize("host, model", [("host", "HydraulicPlant"), ("host3", "HydraulicPlant3")])
def test_failed_instantiation_then_calls_is_an_error_not_a_segfault(fmus, host, model, tmp_path):
    """fmi4c goes on after a failed instantiate: the shim returns an error for the NULL
    instance (the old FMI 2 shim segfaulted in fmi2SetupExperiment)."""
    _debian_python()
    broken = _broken_copy(fmus[model], tmp_path)
    proc = subprocess.run([str(tool(host)), str(broken)], capture_output=True, text=True,
                          env=CLEAN, timeout=120)
    text = proc.stdout + proc.stderr
    assert proc.returncode > 0, (proc.returncode, text)
    assert "broken on purpose" in text, text   # the cause reaches the user


# --- everything Python inside the FMU ----------------------------------------------------------------
def test_core_and_fmi3_fmus_import_no_fmi2_package(fmus):
    """The core imports no FMI package; the FMI 3 FMUs do not use pythonfmu (FMI 2)."""
    import re
    pat = re.compile(rb"^\s*(from|import)\s+pythonfmu(\s|\.|$)", re.M)
    core = ROOT / "fmu_src" / "hydroservo"
    for p in core.glob("*.py"):
        assert not re.search(rb"^\s*(from|import)\s+pythonfmu", p.read_bytes(), re.M), p
    for model in ("HydraulicPlant3", "HydraulicPlantME"):
        with zipfile.ZipFile(fmus[model]) as z:
            for name in z.namelist():
                if name.endswith(".py"):
                    assert not pat.search(z.read(name)), (model, name)
            assert any(n.startswith("resources/pythonfmu3/") for n in z.namelist())


def test_numpy_free_core_gives_the_same_numbers_bit_for_bit():
    """The FMU path of the core without numpy (lists, plain Python) against numpy + numba."""
    code = textwrap.dedent("""
        import sys, json
        from hydroservo import controller as ctl, trajectory as tr
        from hydroservo.jit import np, zeros
        from hydroservo.plant import Plant
        from hydroservo.rig import nominal_rig
        rig = nominal_rig()
        pl = Plant(rig.plant_vector(), Ts=rig.Ts)
        Pc = ctl.controller_vector(rig)
        cs = ctl.new_state()
        Pt = tr.sine(0.61, 0.05, 2.0)
        ref, out = zeros(7), zeros(tr.N_OUT)
        rec = []
        for k in range(400):
            tr.evaluate(k * rig.Ts, Pt, out)
            for i in range(6):
                ref[i] = out[i]
            x, v, p1, p2, F = pl.outputs()
            u = ctl.control(x, p1, p2, ref, Pc, cs)
            pl.step(u)
            rec.append([float(u), *(float(y) for y in pl.outputs())])
        print(json.dumps({"numpy": type(np).__name__, "rec": rec}))
    """)
    runs = {}
    for label, env in (("pure", {"HYDROSERVO_NO_NUMPY": "1", "HYDROSERVO_JIT": "off"}),
                       ("numba", {"HYDROSERVO_JIT": "on"})):
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              env=dict(os.environ, **env))
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[label] = json.loads(proc.stdout)
    assert runs["pure"]["numpy"] == "type"            # ListNumpy, a class
    assert runs["numba"]["numpy"] == "module"
    assert runs["pure"]["rec"] == runs["numba"]["rec"]  # exact float equality
    assert len({round(r[1], 6) for r in runs["pure"]["rec"]}) > 100   # it moved


@pytest.mark.parametrize("model", ["HydraulicPlant", "NonlinearController", "LinearController",
                                   "Trajectory", "HydraulicRig", "HydraulicPlant3",
                                   "HydraulicPlantME"])
def test_documentation_index_html(fmus, model):
    from fmpy import read_model_description
    md = read_model_description(str(fmus[model]))
    with zipfile.ZipFile(fmus[model]) as z:
        page = z.read("documentation/index.html").decode()
    for v in md.modelVariables:
        assert f"<td>{v.name}</td>" in page, v.name
        if getattr(v, "unit", None):
            assert f"<td>{v.unit}</td>" in page, (v.name, v.unit)
    for text in ("Equations", "Host requirements", "libpython", "HYDROSERVO_LIBPYTHON"):
        assert text in page, text
    assert ("Model Exchange" in page) if model.endswith("ME") else ("Sampled-data convention" in page)


def _glibc_versions(data, tmp_path):
    p = tmp_path / "lib.so"
    p.write_bytes(data)
    out = subprocess.run(["objdump", "-T", str(p)], capture_output=True, text=True, check=True).stdout
    import re
    return {tuple(int(x) for x in m.split(".")) for m in re.findall(r"GLIBC_(\d+(?:\.\d+)*)", out)}


@pytest.mark.parametrize("model, plat", [("HydraulicPlant", "linux64"), ("HydraulicPlant3", "x86_64-linux")])
def test_shims_load_on_glibc_2_17(fmus, model, plat, tmp_path):
    """No GLIBC_ symbol version newer than 2.17 (was dlopen@GLIBC_2.34)."""
    if shutil.which("objdump") is None:
        pytest.fail("objdump (binutils) is needed")
    with zipfile.ZipFile(fmus[model]) as z:
        shim = z.read(f"binaries/{plat}/{model}.so")
    versions = _glibc_versions(shim, tmp_path)
    assert versions and max(versions) <= (2, 17), sorted(versions)


@pytest.mark.parametrize("model, plat", [("HydraulicPlant", "win64"), ("HydraulicPlant3", "x86_64-windows")])
def test_windows_binaries_carry_the_status_shim(fmus, model, plat):
    """Cross-compiled with mingw-w64 (Debian gcc-mingw-w64-x86-64); built, not run (untested on
    Windows): the DLL named after the model is the shim, pythonfmu's is beside it."""
    if shutil.which("x86_64-w64-mingw32-gcc") is None:
        pytest.fail("x86_64-w64-mingw32-gcc is needed (apt-get install gcc-mingw-w64-x86-64)")
    with zipfile.ZipFile(fmus[model]) as z:
        names = z.namelist()
        dll = z.read(f"binaries/{plat}/{model}.dll")
    real = "pythonfmu3-export.dll" if model.endswith("3") else "pythonfmu-export.dll"
    assert f"binaries/{plat}/{real}" in names
    assert dll[:2] == b"MZ" and real.encode() in dll and b"status shim" in dll


# --- numba: a per-user cache, no recompilation at a fresh unzip -----------------------------------------
def _cache_files(d):
    return {p.name: p.stat().st_mtime_ns for p in Path(d).rglob("*") if p.is_file()}


@pytest.mark.slow
def test_numba_cache_is_per_user_and_survives_fresh_unzips(fmus, tmp_path):
    """Issue 12 item 4: a host that has not imported hydroservo runs the bundled core.  With a
    cold cache the first run uses plain Python (no compile in doStep) and a background process
    warms the per-user cache; later fresh unzips load it without compiling.  The numbers of
    both paths are the same."""
    cache = tmp_path / "cache"
    env = {"HYDROSERVO_CACHE_DIR": str(cache)}
    fmu = fmus["HydraulicPlant"]
    inp = _write_input(tmp_path / "in.csv", "HydraulicPlant", 300)
    first = _fmpy_run(fmu, inp, 300 * H, tmp_path / "r1.json", env)
    deadline = time.time() + 600
    marks = []
    while time.time() < deadline:
        marks = list(cache.glob("numba-*/WARM"))
        if marks and not list(cache.glob("numba-*/WARMING")):
            break
        time.sleep(1.0)
    assert marks, f"the cache was not warmed: {sorted(_cache_files(cache))}"
    files = _cache_files(cache)
    assert any(n.startswith("hydroservo_plant") or "plant" in n for n in files if n.endswith(".nbi")), files
    second = _fmpy_run(fmu, inp, 300 * H, tmp_path / "r2.json", env)   # a fresh unzip
    third = _fmpy_run(fmu, inp, 300 * H, tmp_path / "r3.json", env)
    assert _cache_files(cache) == files or all(
        n in files for n in _cache_files(cache) if n.endswith((".nbi", ".nbc"))), "recompiled"
    assert first == second == third


# --- the FMI 2 exit-time abort ----------------------------------------------------------------------
def _dev_libpython():
    d = sysconfig.get_config_var("LIBDIR") or ""
    for k in ("INSTSONAME", "LDLIBRARY"):
        p = Path(d) / (sysconfig.get_config_var(k) or "")
        if p.is_file() and ".so" in p.name:
            return p
    pytest.fail(f"the test Python {sys.executable} has no shared libpython")


@pytest.mark.slow
def test_fifty_fmusim_runs_with_numba_exit_cleanly(fmus, tmp_path):
    """Issue 12 item 5: 50 consecutive fmusim runs of the FMI 2 plant with numba (the test
    Python's libpython, which has numba) all exit with status 0 (was: 'corrupted
    double-linked list', rc 134, in 5 of 42 runs)."""
    lib = _dev_libpython()
    warm = subprocess.run([sys.executable, "-c", "import hydroservo.jit as j; print(j.warm())"],
                          capture_output=True, text=True, env=dict(os.environ, HYDROSERVO_JIT="on"))
    assert warm.returncode == 0, warm.stderr
    env = dict(CLEAN, HYDROSERVO_LIBPYTHON=str(lib), HOME=str(Path.home()))
    inp = _write_input(tmp_path / "in.csv", "HydraulicPlant", 100)
    bad = []
    for i in range(50):
        proc = _fmusim(fmus["HydraulicPlant"], tmp_path / f"o{i}.csv", 100 * H, inp, env=env)
        if proc.returncode != 0:
            bad.append((i, proc.returncode, (proc.stdout + proc.stderr)[-300:]))
    assert not bad, bad


# --- Model Exchange in stock fmusim with CVode ----------------------------------------------------
@pytest.mark.parametrize("name", ["position_sine_8.5hz", "force_sine_20hz"])
def test_fmusim_me_cvode_replays_the_reference_inside_its_tube(fmus, name, tmp_path):
    """Issue 12 item 6: the ME plant in stock fmusim (CVode, a plain Debian Python), fed the
    stored reference's valve command u, gives the reference's x, v, p1, p2, F inside the
    stored tube.  (Was: 'cvRcheck2 Root found at and very near t' at the first breakaway;
    and u interpolated linearly by the importer, 1 % off the bench's held u.)"""
    _debian_python()
    import numpy as np

    from bench.experiment.experiment import experiment
    from bench.experiment.slots import plant_parameters
    from bench.verify import reference as R
    from bench.verify import tube
    case = R.get_case(name)
    ref = R.load_reference(name)
    params = plant_parameters(experiment(case.scenario))
    with open(tmp_path / "u.csv", "w") as f:
        f.write("time,u\n")
        for t, u in zip(ref.time, ref.data["u"]):
            f.write(f"{float(t)!r},{float(u)!r}\n")
    starts = []
    for k, v in params.items():
        if k != "n_sub":
            starts += ["--start-value", k, repr(float(v))]
    proc = _fmusim(fmus["HydraulicPlantME"], tmp_path / "out.csv", float(ref.time[-1]),
                   tmp_path / "u.csv", interface="me",
                   extra=["--solver", "cvode", "--tolerance", "1e-9", *starts])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = np.genfromtxt(tmp_path / "out.csv", delimiter=",", names=True)
    assert got["time"][-1] == pytest.approx(ref.time[-1])
    for var in ("x", "v", "p1", "p2", "F"):
        r = tube.compare(var, ref.time, ref.data[var], got["time"], got[var])
        assert r.passed, (var, r.max_excursion, r.half_width)


# --- every supported CPython ----------------------------------------------------------------------
def _libpython_of(minor):
    """A shared libpython3.<minor> on this machine (pyenv or the system), or None."""
    cands = sorted(Path.home().glob(f".pyenv/versions/3.{minor}.*/lib/libpython3.{minor}.so.1.0"))
    cands += [Path(d) / f"libpython3.{minor}.so.1.0" for d in
              ("/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib")]
    return next((c for c in cands if c.is_file()), None)


@pytest.mark.parametrize("minor", [8, 9, 10, 11, 12, 13])
def test_fmusim_with_each_cpython_3_8_to_3_13(fmus, minor, tmp_path):
    """The FMI 2 and FMI 3 plants in fmusim with libpython 3.8 ... 3.13 (HYDROSERVO_LIBPYTHON):
    the same numbers as with fmpy (3.10 and older have no tomllib: the core's own reader is
    used). pythonfmu's libraries use the stable ABI, so the Python code sets the minimum: with
    3.8 the FMI 3 plant fails with the import error (pythonfmu3 needs 3.9), not a crash."""
    lib = _libpython_of(minor)
    if lib is None:
        pytest.skip(f"no shared libpython3.{minor} installed here")
    inp = _write_input(tmp_path / "in.csv", "HydraulicPlant", 200)
    ref = _fmpy_run(fmus["HydraulicPlant"], inp, 200 * H, tmp_path / "ref.json")
    env = dict(CLEAN, HYDROSERVO_LIBPYTHON=str(lib), HYDROSERVO_JIT="off")
    for model in ("HydraulicPlant", "HydraulicPlant3"):
        proc = _fmusim(fmus[model], tmp_path / f"{model}.csv", 200 * H, inp, env=env)
        if model == "HydraulicPlant3" and minor < 9:
            assert 0 < proc.returncode < 128, (proc.returncode, proc.stdout + proc.stderr)
            assert "does not import" in proc.stdout + proc.stderr
            continue
        assert proc.returncode == 0, (lib, proc.stdout + proc.stderr)
        got = _read_csv(tmp_path / f"{model}.csv")
        for name in ("x", "p1", "p2"):
            assert _max_rel(got[name][:201], ref[name][:201]) <= 1e-9, (lib, model, name)
