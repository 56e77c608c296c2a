"""The platform floor of the FMUs: every Linux library in every FMU loads on
x86_64 glibc >= 2.17 without a libstdc++ of the host.

Read with binutils' ``objdump -T`` / ``-p`` (tools/install-test-tools.sh),
independently of the build's own ELF reader (fmubuild.elf), which is checked
against objdump here too.  Also: pythonfmu's library compiled by fmubuild
behaves as pythonfmu 0.7.0's (setup_experiment gets the stop time and the
tolerance), is cached, and the build fails clearly without a compiler or
with a library above the floor.
"""
import re
import shutil
import subprocess
import sys
import textwrap
import zipfile

import pytest

pytestmark = pytest.mark.fmu

FLOOR = (2, 17)
ALL_MODELS = ("HydraulicPlant", "NonlinearController", "LinearController", "Trajectory", "HydraulicRig",
              "HydraulicPlant3", "HydraulicPlantME")
HOST_LIBS = {"libc.so.6", "libm.so.6", "libdl.so.2", "libpthread.so.0", "librt.so.1", "libgcc_s.so.1",
             "ld-linux-x86-64.so.2"}


def _objdump(*args):
    if shutil.which("objdump") is None:
        pytest.fail("objdump (binutils) is needed: bash tools/install-test-tools.sh")
    return subprocess.run(["objdump", *args], capture_output=True, text=True, check=True).stdout


def _versions(path):
    """{(provider, version tuple): [symbols]} of the symbol versions a library needs (objdump -T)."""
    out = {}
    for line in _objdump("-T", str(path)).splitlines():
        m = re.search(r"\((GLIBC|GLIBCXX|CXXABI|GCC)_([0-9.]+)\)\s+(\S+)$", line)
        if m and "*UND*" in line:
            key = (m.group(1), tuple(int(x) for x in m.group(2).split(".")))
            out.setdefault(key, []).append(m.group(3))
    return out


def _needed(path):
    return re.findall(r"^\s*NEEDED\s+(\S+)", _objdump("-p", str(path)), re.M)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """The seven FMUs, freshly built by fmubuild (in a child process)."""
    import fmubuild
    out = tmp_path_factory.mktemp("fmus_floor")
    problems = fmubuild.build(list(ALL_MODELS), out=out, quiet=True)
    assert all(not p for p in problems.values()), problems
    return {m: out / f"{m}.fmu" for m in ALL_MODELS}


@pytest.fixture(scope="module")
def linux_libs(fmus, tmp_path_factory):
    """{(model, path in the FMU): extracted file} of every Linux library."""
    root = tmp_path_factory.mktemp("libs")
    libs = {}
    for model, fmu in fmus.items():
        with zipfile.ZipFile(fmu) as z:
            for name in z.namelist():
                if name.startswith("binaries/") and name.endswith(".so"):
                    dest = root / model / name
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    dest.write_bytes(z.read(name))
                    libs[(model, name)] = dest
    return libs


@pytest.mark.parametrize("model", ALL_MODELS)
def test_every_linux_library_needs_at_most_glibc_2_17_and_no_libstdcxx(model, linux_libs):
    """The status shim and pythonfmu's library of each FMU (two per FMU): no
    GLIBC_ version above 2.17, no GLIBCXX_/CXXABI_ version at all, libgcc_s at
    most GCC_4.8.0, and only glibc's libraries and libgcc_s needed."""
    libs = {name: path for (m, name), path in linux_libs.items() if m == model}
    plat = "x86_64-linux" if model in ("HydraulicPlant3", "HydraulicPlantME") else "linux64"
    real = "pythonfmu3-export.so" if plat == "x86_64-linux" else "pythonfmu-export.so"
    assert set(libs) == {f"binaries/{plat}/{model}.so", f"binaries/{plat}/{real}"}
    report = []
    for name, path in sorted(libs.items()):
        versions = _versions(path)
        glibc = max(v for (p, v) in versions if p == "GLIBC")
        assert glibc >= (2, 2, 5), (name, versions)   # the parser saw glibc's versions at all
        for (provider, v), symbols in sorted(versions.items()):
            if (provider == "GLIBC" and v > FLOOR) or provider in ("GLIBCXX", "CXXABI") \
                    or (provider == "GCC" and v > (4, 8, 0)):
                report.append(f"{name}: {provider}_{'.'.join(map(str, v))} ({', '.join(sorted(symbols)[:6])})")
        extra = set(_needed(path)) - HOST_LIBS
        if extra:
            report.append(f"{name}: needs {sorted(extra)}")
    assert not report, "\n".join(report)


def test_the_builds_own_elf_reader_agrees_with_objdump(linux_libs):
    """fmubuild.elf (which the build's floor check uses) reads the same
    version needs, symbols and NEEDED entries as objdump."""
    from fmubuild import elf
    for (_, name), path in sorted(linux_libs.items()):
        data = path.read_bytes()
        ours = {}
        for (_, version), symbols in elf.version_needs(data).items():
            provider, _, number = version.rpartition("_")
            if provider in ("GLIBC", "GLIBCXX", "CXXABI", "GCC"):   # objdump -T omits the providing file
                key = (provider, tuple(int(x) for x in number.split(".")))
                ours[key] = sorted(ours.get(key, []) + symbols)
        theirs = {k: sorted(v) for k, v in _versions(path).items()}
        assert ours == theirs, name
        assert elf.needed(data) == _needed(path), name


def test_pythonfmus_library_is_compiled_here_not_the_shipped_one(fmus):
    """The FMI 2 library in the FMU is fmubuild's (static libstdc++, only the
    FMI functions exported), and carries pythonfmu's ``pyState`` symbol that
    the shim's exit fix needs."""
    from importlib.metadata import distribution

    from fmubuild import exportlib, shim
    shipped = distribution("pythonfmu").locate_file(
        "pythonfmu/resources/binaries/linux64/libpythonfmu-export.so").read_bytes()
    with zipfile.ZipFile(fmus["HydraulicPlant"]) as z:
        lib = z.read("binaries/linux64/pythonfmu-export.so")
    assert lib != shipped
    assert lib == exportlib.library(2, quiet=True).read_bytes()
    assert shim.pystate_offset(lib) is not None
    assert exportlib.floor_problems(lib) == []
    assert exportlib.floor_problems(shipped) != []   # GLIBC_2.32 and libstdc++


def test_setup_experiment_gets_stop_time_and_tolerance(tmp_path):
    """pythonfmu 0.7.0's C++ passes fmi2SetupExperiment's stop time and
    tolerance to the Python ``setup_experiment`` (0.6.9's passed the start
    time only; fmubuild applies 0.7.0's change to 0.6.9's sources)."""
    import fmubuild
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    script = tmp_path / "ExperimentEcho.py"
    script.write_text(textwrap.dedent('''
        from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


        class ExperimentEcho(Fmi2Slave):
            description = "echoes the arguments of setup_experiment"

            def __init__(self, **kwargs):
                super().__init__(**kwargs)
                self.stop, self.tol = -1.0, -1.0
                self.register_variable(Real("stop", causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.discrete, description="stop time, s"))
                self.register_variable(Real("tol", causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.discrete, description="tolerance, 1"))

            def setup_experiment(self, start_time, stop_time=None, tolerance=None):
                self.stop = -2.0 if stop_time is None else stop_time
                self.tol = -2.0 if tolerance is None else tolerance

            def do_step(self, current_time, step_size):
                return True
    '''))
    out = tmp_path / "fmus"
    problems = fmubuild.build(out=out, quiet=True, scripts=[script])
    assert problems == {"ExperimentEcho": []}
    fmu = out / "ExperimentEcho.fmu"
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = extract(str(fmu), unzipdir=str(tmp_path / "unzipped"))
    got = []
    for kwargs in ({"stopTime": 0.75, "tolerance": 1e-5}, {}):
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="ExperimentEcho",
                          instanceName="echo")
        slave.instantiate()
        slave.setupExperiment(startTime=0.0, **kwargs)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        got.append(slave.getReal([vr["stop"], vr["tol"]]))
        slave.terminate()
        slave.freeInstance()
    assert got == [[0.75, 1e-5], [-2.0, -2.0]]


def test_the_compiled_libraries_are_cached_by_source_and_flags(monkeypatch):
    """A second build compiles nothing (the same file, untouched); other
    flags or another source give another cache entry."""
    from fmubuild import exportlib
    first = exportlib.libraries([2, 3], quiet=True)
    stamps = {g: p.stat().st_mtime_ns for g, p in first.items()}

    popen = subprocess.Popen

    def no_compiling(cmd, *args, **kwargs):
        if "-c" in cmd or "-shared" in cmd:
            raise AssertionError(f"compiled although cached: {cmd}")
        return popen(cmd, *args, **kwargs)
    monkeypatch.setattr(subprocess, "Popen", no_compiling)
    assert exportlib.libraries([2, 3], quiet=True) == first
    assert {g: p.stat().st_mtime_ns for g, p in first.items()} == stamps
    cxx = exportlib.compiler()
    identity = exportlib._compiler_identity(cxx)
    include = exportlib._python_include()
    assert exportlib._plan(2, cxx, identity, include, True)[0] == first[2]
    monkeypatch.setattr(exportlib, "CXXFLAGS", exportlib.CXXFLAGS + ("-O3",))
    assert exportlib._plan(2, cxx, identity, include, True)[0] != first[2]
    monkeypatch.undo()
    patched = exportlib.FMI2_PATCHES[0][:2] + (exportlib.FMI2_PATCHES[0][2] + "            // other source\n",)
    monkeypatch.setattr(exportlib, "FMI2_PATCHES", (patched,))
    assert exportlib._plan(2, cxx, identity, include, True)[0] != first[2]


def test_no_compiler_is_a_one_line_error_at_the_cli(tmp_path):
    """``build_fmus.py`` without a C++ compiler: exit 2, one line naming the
    missing compiler and the Debian package; nothing written."""
    import os
    env = dict(os.environ, CXX=str(tmp_path / "no-such-g++"))
    proc = subprocess.run([sys.executable, "-m", "fmubuild", "--out", str(tmp_path / "out"), "Trajectory"],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("build_fmus: error: CXX=") and "no-such-g++ not found" in lines[0]
    assert "apt-get install g++" in lines[0]
    assert not list((tmp_path / "out").glob("*.fmu"))


def test_the_floor_check_names_what_is_too_new(tmp_path):
    """A library linked the ordinary way on this host (glibc 2.36, dynamic
    libstdc++) is refused with its versions and symbols named."""
    from fmubuild import exportlib
    cxx = exportlib.compiler()
    src = tmp_path / "too_new.cpp"
    src.write_text(textwrap.dedent("""
        #include <pthread.h>
        #include <string>
        static void *run(void *) { return nullptr; }
        extern "C" int start(void) { pthread_t t; return pthread_create(&t, nullptr, run, nullptr); }
        extern "C" unsigned long length(const char *s) { return std::string(s).size(); }
    """))
    lib = tmp_path / "too_new.so"
    subprocess.run([cxx, "-shared", "-fPIC", "-O1", str(src), "-o", str(lib)], check=True)
    problems = exportlib.floor_problems(lib.read_bytes())
    assert any(p.startswith("GLIBC_2.34 (") and "pthread_create" in p for p in problems), problems
    assert any(p.startswith("GLIBCXX_") for p in problems), problems
    assert "needs libstdc++.so.6" in problems, problems
    assert (("GLIBC", (2, 34)) in _versions(lib))   # objdump agrees

