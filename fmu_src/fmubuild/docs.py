"""documentation/index.html of every FMU: variables with units, the
equations, the sampled-data convention and the host requirements."""
import html
from xml.etree import ElementTree as ET

__all__ = ["index_html"]

_EQUATIONS = {
    "plant": """
<p>Sohl &amp; Bobrow (1999), eqs. (1)-(7) and (17), in <code>hydroservo</code>
(<code>valve.py</code>, <code>chamber.py</code>, <code>friction.py</code>, <code>plant.py</code>):</p>
<ul>
<li>valve flows (1)-(2): q1 = c1 u sg(ps - p1) for u &ge; 0, c2 u sg(p1 - pr) for u &lt; 0;
 q2 = -c3 u sg(p2 - pr) for u &ge; 0, -c4 u sg(ps - p2) for u &lt; 0, with sg(dp) = sign(dp)
 sqrt(|dp|) made laminar for |dp| &lt; dp_lam; u saturated at &plusmn;u_max;</li>
<li>chambers (3)-(4): dp1/dt = beta/V1 (q1 - A1 v), dp2/dt = beta/V2 (q2 + A2 v),
 V1 = V10 + A1 x, V2 = V20 + A2 (stroke - x); pressures floored at p_floor;</li>
<li>force (5): F = p1 A1 - p2 A2; motion (17): m dv/dt = F - F_f(v), dx/dt = v;</li>
<li>friction: Coulomb (coulomb_pos / coulomb_neg) plus viscous; the piston sticks at v = 0 while F
 stays inside the breakaway band; inelastic end stops at x = 0 and x = stroke.</li>
</ul>""",
    "NonlinearController": """
<p>The nonlinear law of Sohl &amp; Bobrow (1999), eqs. (7), (10), (16)
(<code>hydroservo/controller.py</code>): desired force F_d = m a_ref - kv (v - v_ref) -
kp (x - x_ref) + g_hat(v) (16); force loop dF/dt = dF_d/dt - kF (F - F_d) (10) solved for u through the
valve gain z of (7); v and a from an observer on the measured position.</p>""",
    "LinearController": """
<p>P and PD position laws (section VIII.B, <code>hydroservo/controller.py</code>):
u = -kP (x - x_ref) - kV (v_hat - v_ref) + u_ref, saturated at &plusmn;u_max.</p>""",
    "Trajectory": """
<p>Reference signals (<code>hydroservo/trajectory.py</code>): position sine, smooth moves
(quintic rise), force sine, valve-command chirp and PRBS; outputs are the references at the
current time.</p>""",
}

_CONVENTION_CS = """
<p><b>Sampled-data convention (co-simulation).</b> In <code>doStep(t, h)</code> the FMU uses the
inputs set for time t and holds them over [t, t + h) (zero-order hold; the valve command u is held);
after the step the outputs are the values at t + h. Outputs have no direct feedthrough (they
change only in doStep). A controller computes u_k from the measurements at t_k in doStep(t_k, h),
so the bench's loop is trajectory &rarr; controller &rarr; plant in Gauss-Seidel order with a 2 ms
step (docs/INTERFACES.md of the bench).</p>"""

_LIFECYCLE_CS = """
<p><b>Life cycle and time.</b> The FMI {v} co-simulation state machine is enforced: instantiated
&rarr; initialization mode &rarr; step mode &rarr; terminated (reset returns to instantiated). A
call in the wrong state (doStep before exitInitializationMode or after terminate, a second
enterInitializationMode, ...) returns fmi{n}Error with a message naming the call and the state,
and changes nothing. <code>doStep(t, h)</code> must continue the last step: t equals the end of the
previous step within 1e-9 &middot; max(1, |t|) ({first}; after a restored FMU state, at the
restored time). The communication step size is bounded:
<b>0 &lt; h &le; 1 s</b> (<code>MAX_STEP</code>; the bench steps with h = Ts = 2 ms). A step
that goes backwards, skips ahead or has h outside that range is refused with fmi{n}Error before
anything is computed; the instance stays usable.</p>"""

_FIRST_STEP = {
    False: "the first step starts at the start time of fmi2SetupExperiment",
    True: "pythonfmu3 does not pass the startTime of fmi3EnterInitializationMode to the FMU, so "
          "the first step's communication point is taken as the start time",
}

_CONVENTION_ME = """
<p><b>Model Exchange.</b> The importer integrates the continuous states x, v, p1, p2; the friction
mode (+1, -1 sliding, 0 stuck) and the end stops are handled at state events (event indicators
z_*), where the FMU reports valuesOfContinuousStatesChanged so the solver restarts. The valve
command u is a <i>discrete</i> input: it changes only at events, so importers hold it between
input samples (as the bench's sampled-data loop does) instead of interpolating it.</p>"""

_HOST = """
<h2>Host requirements</h2>
<ul>
<li>Linux x86_64 with glibc &ge; 2.17 (Ubuntu 14.04+, Debian 8+, RHEL/CentOS 7+), nothing of
libstdc++: the status shim needs glibc 2.7 symbols, pythonfmu{three}'s library, compiled by the
bench's build from pythonfmu{three}'s sources, needs symbol versions up to {pyfmu_floor}, and
libgcc_s.so.1 (on every glibc system).</li>
<li>CPython &ge; {python} with its shared library (libpython3.X.so), any version from there on:
pythonfmu{three}'s library uses Python's stable ABI (tested with {python}-3.13). In a Python host
(fmpy, libcosimpy) the host's interpreter is used. In a C host the FMU loads libpython itself,
from <code>$HYDROSERVO_LIBPYTHON</code>, else the <code>python3</code> on PATH (asked through
sysconfig), else /usr/lib/x86_64-linux-gnu, /usr/lib64, /usr/lib, /usr/local/lib
(libpython3.14 .. 3.8); if none is found instantiation fails with an error message listing where
it looked.</li>
<li>No other package: the physics core and the pythonfmu runtime are inside the FMU
(<code>resources/</code>). numpy is optional (without it the core runs on Python lists, with the
same numbers; the rig's sensor noise and line dynamics need numpy). numba is optional: when
importable, the kernels are compiled once into a per-user cache (<code>~/.cache/hydroservo</code>,
or <code>$HYDROSERVO_CACHE_DIR</code>), warmed by a background process, never in doStep;
<code>HYDROSERVO_JIT=off</code> disables it.</li>
<li>Windows x86-64 (built, never run): when the FMU was built with mingw-w64 the DLL named after
the model is the status shim in front of pythonfmu{three}'s own DLL, which imports python3.dll:
the folder of a 64-bit CPython &ge; {python} (python3.dll and python3X.dll) must be on PATH, or
both DLLs copied beside the FMU's DLLs (binaries/{winplat}/ of the unzipped FMU){msvc}.</li>
</ul>"""


def _variables_table(md_root, fmi3):
    rows = []
    if fmi3:
        svs = list(md_root.find("ModelVariables"))
        for sv in svs:
            rows.append((sv.get("name"), sv.tag, sv.get("causality", "local"),
                         sv.get("variability", ""), sv.get("unit", ""), sv.get("start", ""),
                         sv.get("description", "")))
    else:
        for sv in md_root.find("ModelVariables"):
            typ = sv[0]
            rows.append((sv.get("name"), typ.tag, sv.get("causality", "local"),
                         sv.get("variability", ""), typ.get("unit", ""), typ.get("start", ""),
                         sv.get("description", "")))
    out = ["<table><tr><th>name</th><th>type</th><th>causality</th><th>variability</th>"
           "<th>unit</th><th>start</th><th>description</th></tr>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def index_html(model: str, md_bytes: bytes, fmi3: bool, pyfmu_floor: str, user: bool = False) -> bytes:
    """The documentation page of an FMU from its final model description.

    Parameters
    ----------
    model : str
        The model name.
    md_bytes : bytes
        The (rewritten) modelDescription.xml.
    fmi3 : bool
        True for an FMI 3.0 FMU.
    pyfmu_floor : str
        The symbol versions pythonfmu's Linux library needs, as text.
    user : bool
        A user's own script (not one of the bench's FMUs): no equations, no
        claims about the bench's life-cycle checks, only the host requirements
        and the variables.
    """
    root = ET.fromstring(md_bytes)
    me = root.find("ModelExchange") is not None
    kind = "plant" if model.startswith("Hydraulic") else model
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(model)}</title><style>body{{font-family:sans-serif;max-width:70em}}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;"
        "font-size:90%}</style></head><body>",
        f"<h1>{html.escape(model)} (FMI {'3.0' if fmi3 else '2.0'} "
        f"{'Model Exchange' if me else 'co-simulation'})</h1>",
        f"<p>{html.escape(root.get('description', ''))}</p>",
        *(["<p>Built from a user's pythonfmu script by the bench's build machinery: its "
            "equations, conventions and state checks are the script's own.</p>"] if user else
          ["<h2>Equations</h2>", _EQUATIONS.get(kind, ""),
           _CONVENTION_ME if me else _CONVENTION_CS,
           "" if me else _LIFECYCLE_CS.format(v="3.0" if fmi3 else "2.0", n=3 if fmi3 else 2,
                                              first=_FIRST_STEP[fmi3])]),
        _HOST.format(pyfmu_floor=html.escape(pyfmu_floor), three="3" if fmi3 else "",
                     python="3.9" if fmi3 else "3.8", winplat="x86_64-windows" if fmi3 else "win64",
                     msvc="" if fmi3 else "; it also needs the Microsoft Visual C++ 2015-2022 "
                                          "redistributable (x64: msvcp140.dll, vcruntime140.dll)"),
        "<h2>Variables</h2>", _variables_table(root, fmi3),
        "<p>Built by the hydroservo bench (fmubuild).</p></body></html>",
    ]
    return "\n".join(parts).encode("utf-8")
