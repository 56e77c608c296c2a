"""The values an experiment may take: one validation for every runner.

Every runner -- the in-process loop (:func:`hydroservo.closed_loop.simulate`),
the FMUs through fmpy, fmusim, the SSP and HIL runners -- starts from
:func:`bench.experiment.experiment.experiment`, which checks the resolved
experiment here before it returns it.  So a value is refused by every path,
with the same one-line message naming it, before anything is computed or
allocated; the FMUs' own checks stay behind as a second line.  The scenario
file loader asks the same functions about a file's numbers (without a rig),
so its message names the file, the line and the key.

What is refused (:func:`trajectory_problem`, :func:`controller_problem`,
:func:`rig_problem`):

- a trajectory value that is not a finite number (``freq = nan``);
- frequencies below 0 or above the Nyquist frequency rate/2 of the rig
  (sine ``freq``, force sine ``ffreq``, chirp ``u_f0``/``u_f1``); negative
  durations and start times (``u_T``, ``u_prbs_dt``, move start times); move
  rise times that are not > 0;
- a position reference that leaves the stroke [0, stroke]: the sine's
  x0 +- amp (``amp = 1e300``), the position at the start and end of every move;
- a force reference outside the fluid force the cylinder can give at the
  supply and return pressures, [pr*A1 - ps*A2, ps*A1 - pr*A2] (eq. 4);
- a command signal that leaves the normalised valve range:
  |u_off| + |u_amp| + |u_prbs| > 1;
- a controller setting outside the range of its table
  (:data:`hydroservo.controller.CONTROLLER_SETTINGS`, which the controller
  FMUs check too), or any controller value that is not finite;
- a rig whose sampling the runners cannot take: ``rate`` below
  :data:`MIN_RATE` (the FMUs refuse communication steps above 1 s), or
  ``adc_bits`` not an integer in [1, :data:`MAX_ADC_BITS`] (the rig
  emulator FMU's range; 2**adc_bits must be a float).
"""
from __future__ import annotations

import math

import numpy as np
from hydroservo import controller as ctl
from hydroservo import trajectory as traj

from bench.experiment import slots as _slots

__all__ = ["MIN_RATE", "MAX_ADC_BITS", "MAX_COMMAND", "trajectory_values", "trajectory_problem",
           "controller_problem", "rig_problem"]

#: Lowest sampling rate, Hz: the bench's FMUs refuse a communication step above 1 s
#: (hydroservo_fmu.MAX_STEP), so no runner takes a rig sampled slower.
MIN_RATE = 1.0
#: Largest converter resolution, bits (the HydraulicRig FMU's adc_bits range).
MAX_ADC_BITS = 64
#: Largest |u_off| + |u_amp| + |u_prbs| of a command signal (commands are normalised).
MAX_COMMAND = 1.0

_FREQUENCIES = {"freq": "sine frequency", "ffreq": "force frequency",
                "u_f0": "chirp start frequency", "u_f1": "chirp end frequency"}
_COMMAND = ("u_off", "u_amp", "u_f0", "u_f1", "u_T", "u_prbs", "u_prbs_dt")


def trajectory_values(Pt) -> dict:
    """``{name: value}`` of a trajectory vector, named as the Trajectory FMU names them
    (``kind``, ``x0``, ``amp`` ... ``move_t_0``), only the values its kind uses.

    Parameters
    ----------
    Pt : array
        The trajectory vector (:mod:`hydroservo.trajectory`).
    """
    v = {s.name: float(Pt[s.index]) for s in _slots.TRAJECTORY_SLOTS}
    kind = v["kind"]
    names = ["x0", *_COMMAND]
    if kind == traj.SINE:
        names += ["amp", "freq"]
    elif kind == traj.FORCE_SINE:
        names += ["f0", "famp", "ffreq"]
    elif math.isfinite(v["n_moves"]):
        for i in range(max(0, min(int(v["n_moves"]), traj.MAX_MOVES))):
            names += [f"move_t_{i}", f"move_d_{i}", f"move_T_{i}"]
    return {"kind": kind, "n_moves": v["n_moves"], **{n: v[n] for n in names}}


def _g(x):
    return f"{x:.6g}"


def trajectory_problem(Pt, P=None, rate=None):
    """The first trajectory value no runner may take, as ``(name, message)``; None if none.

    Parameters
    ----------
    Pt : array
        The trajectory vector.
    P : array, optional
        The plant vector (stroke, pressures, areas) for the position and
        force ranges; None: only the checks that need no rig.
    rate : float, optional
        The sampling rate, Hz, for the Nyquist bound.
    """
    from hydroservo.parameters import A1, A2, PR, PS, STROKE
    v = trajectory_values(Pt)
    if v["kind"] not in (traj.SINE, traj.STEPS, traj.FORCE_SINE):
        return "kind", f"kind = {v['kind']!r} must be 0 (sine), 1 (moves) or 2 (force sine)"
    for name, x in v.items():
        if not math.isfinite(x):
            return name, f"{name} = {x!r} is not a finite number"
    nyquist = 0.5 * rate if rate else math.inf
    for name, what in _FREQUENCIES.items():
        if name in v and not 0.0 <= v[name] <= nyquist:
            return name, (f"{name} = {v[name]!r} Hz: the {what} must be in [0, {_g(nyquist)}] Hz"
                          + (f" (the Nyquist frequency of {_g(rate)} Hz sampling)" if rate else ""))
    for name in ("u_T", "u_prbs_dt"):
        if v[name] < 0:
            return name, f"{name} = {v[name]!r} s must be >= 0"
    moves = [(v[f"move_t_{i}"], v[f"move_d_{i}"], v[f"move_T_{i}"])
             for i in range(traj.MAX_MOVES) if f"move_t_{i}" in v]
    for i, (t0, _, T) in enumerate(moves):
        if t0 < 0:
            return f"move_t_{i}", f"move {i}: start time {t0!r} s must be >= 0"
        if not T > 0:
            return f"move_T_{i}", f"move {i}: rise time {T!r} s must be > 0"
    command = abs(v["u_off"]) + abs(v["u_amp"]) + abs(v["u_prbs"])
    if command > MAX_COMMAND:
        return "u_amp", (f"command signal |u_off| + |u_amp| + |u_prbs| = {_g(command)} leaves the "
                         f"normalised valve range [-{MAX_COMMAND:g}, {MAX_COMMAND:g}]")
    if P is None:
        return None
    stroke = float(P[STROKE])
    x0 = v["x0"]
    if v["kind"] == traj.SINE:
        lo, hi = x0 - abs(v["amp"]), x0 + abs(v["amp"])
        if lo < 0 or hi > stroke:
            return "amp", (f"amp = {v['amp']!r} m: the sine x0 +- amp = [{_g(lo)}, {_g(hi)}] m "
                           f"leaves the stroke [0, {_g(stroke)}] m")
    elif v["kind"] == traj.FORCE_SINE:
        f_lo = float(P[PR] * P[A1] - P[PS] * P[A2])
        f_hi = float(P[PS] * P[A1] - P[PR] * P[A2])
        lo, hi = v["f0"] - abs(v["famp"]), v["f0"] + abs(v["famp"])
        if lo < f_lo or hi > f_hi:
            return "famp", (f"famp = {v['famp']!r} N, f0 = {v['f0']!r} N: the force reference "
                            f"[{_g(lo)}, {_g(hi)}] N leaves what the cylinder can give at the "
                            f"supply and return pressures, [{_g(f_lo)}, {_g(f_hi)}] N")
    else:
        out = np.zeros(traj.N_OUT)
        for i, (t0, _, T) in enumerate(moves):
            for t in (t0, t0 + T):
                traj.evaluate(t, Pt, out)
                if not 0.0 <= out[0] <= stroke:
                    return f"move_d_{i}", (f"move {i}: the position reference reaches "
                                           f"{_g(out[0])} m at t = {_g(t)} s, outside the "
                                           f"stroke [0, {_g(stroke)}] m")
    return None


def controller_problem(Pc, controller_fmu: str):
    """The first controller value no runner may take, as ``(name, message)``; None if none.

    Parameters
    ----------
    Pc : array
        The controller vector.
    controller_fmu : str
        ``NonlinearController`` or ``LinearController`` (which slots it has).
    """
    ranges = {s.name: (s.lo, s.hi) for s in getattr(ctl, "CONTROLLER_SETTINGS", ())}
    for s in _slots.CONTROLLER_SLOTS[controller_fmu]:
        x = float(Pc[s.index])
        if not math.isfinite(x):
            return s.name, f"{s.name} = {x!r} is not a finite number"
        lo, hi = ranges.get(s.name, (None, None))
        if lo is not None and hi is not None and not lo <= x <= hi:
            return s.name, f"{s.name} = {x!r} is outside [{lo:g}, {hi:g}]"
    return None


def rig_problem(rig):
    """The first rig value no runner can sample with, as ``(key, message)``; None if none.

    Parameters
    ----------
    rig : hydroservo.rig.Rig
        The rig (its ``rate`` and ``adc_bits``).
    """
    rate, bits = rig["rate"], rig["adc_bits"]
    if rate < MIN_RATE:
        return "rate", (f"rate = {rate!r} Hz is below {MIN_RATE:g} Hz (the FMUs take "
                        f"communication steps of at most {1 / MIN_RATE:g} s)")
    if bits != int(bits) or not 1 <= bits <= MAX_ADC_BITS:
        return "adc_bits", f"adc_bits = {bits:g} must be an integer in [1, {MAX_ADC_BITS}]"
    return None
