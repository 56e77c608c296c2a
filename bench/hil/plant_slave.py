"""The plant side of the HIL loop: a DCP slave stepping an FMU in real time.

``python -m bench hil plant --bind HOST:PORT`` serves HydraulicPlant.fmu
(``rig``: HydraulicRig.fmu, its unmodelled effects set with ``--effects``
as for ``bench record``) through fmpy as a DCP 1.0 slave in soft real time.
The protocol side (states, checks, error codes, sequence counters) is
:class:`bench.hil.dcp.SlaveProtocol`, which answers every PDU as DCPLib's
slave does; this module adds the model, the socket, the paced loop and the
bench's safety rules:

- **One master.**  The address that registered is the master; control and
  data PDUs are taken only from it and from the addresses its CFG_*
  network information names (the targets of the outputs).  A second
  master's STC_register is refused (RSP_nack
  PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE: the slave is busy) and its
  INF_state answered; anything else from another sender is dropped,
  counted and logged with the sender's address.  The master's datagrams
  arrive in a kernel queue of their own (:meth:`bench.hil.dcp.Link.attach`),
  so no other sender can push them out of a full socket buffer.
- **Any layout the master configures** (CFG_input / CFG_output, any data
  ids and positions, any source type DCPLib's ``castAllowed`` converts),
  with the scopes of CFG_scope: the initialization-scope outputs are sent by
  STC_send_outputs, the run-scope ones at every step.  Each output data id
  has its own DAT sequence counter, from 0, never restarted within a
  configuration (a CFG_clear, STC_reset or STC_deregister clears it).
- **Heartbeat as declared.**  ``--heartbeat S`` declares
  ``canMonitorHeartbeat`` with a maximum interval of S seconds: without an
  INF_state for S seconds the slave goes to ERROR_HANDLING (fail-safe
  u = 0, error code PROTOCOL_ERROR_HEARTBEAT_MISSED for INF_error) and
  ERROR_RESOLVED, announced by NTF_state_changed, and waits there for
  STC_reset or STC_deregister.  Without it (the default) a short silence
  of the master changes no state, as DCP requires of a slave that does not
  monitor heartbeats; in RUNNING the watchdog still closes the valve.  A
  session left in ERROR_RESOLVED by a master that never comes back is
  released to ALIVE after ``--release`` seconds (announced, logged), so the
  slave can serve the next master.
- **A silent master is gone.**  Whatever the heartbeat setting, a master
  that sends nothing at all (no control PDU, no command, no INF_state) for
  ``--master-timeout`` seconds (default :data:`DEFAULT_MASTER_TIMEOUT`) in
  any state of a session is taken as gone: ERROR_HANDLING (fail-safe
  u = 0), ERROR_RESOLVED, then ALIVE, each announced, the session reported
  ended.  A crashed or killed master never holds the slave.
- **Any datagram leaves the slave serving.**  The sender is checked before
  anything is decoded: a datagram from an address that is not the master's
  (or one of its configured output targets) costs a counter and nothing
  else; of those only STC_register (refused: busy) and INF_state are
  answered, at most :data:`FOREIGN_ANSWERS_PER_S` per second.  Datagrams of
  the master are decoded and checked as DCPLib's slave checks them; a
  response or notification sent to the slave is dropped and counted.  A
  datagram that raises anyway is counted (``internal_errors``), logged, and
  takes the session to the error path; it never ends the process.

HIL timing convention (the sampled-data convention of docs/INTERFACES.md):
the slave runs its own 500 Hz clock from the moment it enters RUNNING,
``deadline_k = t0 + k*Ts``.  At deadline k it sends y_k (the state at t_k),
then waits for the master's command until the *command deadline*
``deadline_k + window`` (default 0.8*Ts), then steps the FMU
``doStep(t_k, Ts)`` with the newest command held.  The command for step k is
the one whose sequence id is ``k + offset``, the offset fixed by the first
command of the run (a master answering each y_k with one command, as DCPLib
masters and the bench's do, has a constant offset); a command with a newer
id ends the wait as well, an older one is taken as the latest value but
counted late, so a far-ahead or restarted sequence id costs at most one
step's wait and the socket is read at every step whatever the ids.  When
no fresh command has come for ``watchdog`` seconds, the fail-safe u = 0
(valve closed) is applied until commands resume (reported).  The work on
datagrams per step is bounded in time, not in count: the slave reads until
the command deadline while it waits for the command, and drains what is
queued for at most :data:`DRAIN_FRACTION` of Ts after it, so a flood from
another sender (dropped at the address check, a few microseconds each)
neither delays the step nor leaves the master's commands queued behind it.

Counters of the command channel (received, fresh, duplicates, reordered,
late, lost, malformed, held steps, watchdog trips, fail-safe steps,
datagrams from other senders) and the timing statistics are printed at the
end of every session and written as JSON with ``--report FILE``; datagrams
read while no master is registered are counted apart, not in a session.
"""
import json
import math
import struct
import sys
import time
from array import array
from pathlib import Path

import numpy as np
from hydroservo.errors import BenchError

from bench.hil import dcp
from bench.hil.dcp import Error, PduType, State
from bench.hil.realtime import Pacer, Timing, format_summary, quiet_gc
from bench.progress import check_interrupt

__all__ = ["DEFAULT_WINDOW", "DEFAULT_RELEASE", "DEFAULT_MASTER_TIMEOUT", "FmuPlantModel",
           "CorePlantModel", "open_plant_model", "InputChannel", "DcpPlantSlave", "write_reports"]

#: Fraction of Ts the slave waits for the command of a step.
DEFAULT_WINDOW = 0.8
#: Seconds a session left in ERROR_RESOLVED waits for STC_reset/deregister.
DEFAULT_RELEASE = 30.0
#: Seconds without any datagram from the master after which its session is released.
DEFAULT_MASTER_TIMEOUT = 30.0
#: Fraction of Ts spent at most on draining queued datagrams once a step's command is in.
DRAIN_FRACTION = 0.2
#: Answers at most per second to senders that are not the master (busy NACK, INF_state).
FOREIGN_ANSWERS_PER_S = 20
#: Control PDU types a sender that is not the master gets an answer to.
_FOREIGN_ANSWERED = frozenset({PduType.STC_register, PduType.INF_state})
#: PDU types a slave never takes (sent by slaves): responses and notifications.
_TO_MASTERS = frozenset({PduType.RSP_ack, PduType.RSP_nack, PduType.RSP_state_ack,
                         PduType.RSP_error_ack, PduType.RSP_log_ack, PduType.NTF_state_changed,
                         PduType.NTF_log})


def log_stderr(msg):
    print(f"[hil plant] {msg}", file=sys.stderr, flush=True)


def _addr(addr):
    return f"{addr[0]}:{addr[1]}" if addr else "?"


# --- the model behind the slave --------------------------------------------------

class FmuPlantModel:
    """HydraulicPlant / HydraulicRig through fmpy (bench.fmi.unit.FmuUnit)."""

    backend = "fmu"

    def __init__(self, name, path):
        from bench.fmi.unit import load_fmu
        self.name = name
        self.path = Path(path)
        _, self.md = load_fmu(self.path)
        self.unit = None

    def description(self, rate, host, port, heartbeat=None):
        return dcp.description_from_model(self.md, rate, host, port, heartbeat)

    def instantiate(self, parameters):
        """Instantiate and set ``parameters`` ({name: value})."""
        from bench.fmi.unit import FmuUnit
        self.close()
        self.unit = FmuUnit(self.name, self.path, instance_name=f"{self.name}_hil")
        if parameters:
            self.unit.set_parameters(parameters)

    def initialize(self, Ts, stop_time=None):
        self.unit.initialize(Ts, stop_time)

    def io(self, in_names, out_names):
        u = self.unit
        self._in_vr, self._n_in = u.vr_array(in_names, ("input",))
        self._out_vr, self._n_out = u.vr_array(out_names, ("output",))
        self._in = np.zeros(self._n_in)
        self._out = np.zeros(self._n_out)
        self._in_addr = self._in.ctypes.data
        self._out_addr = self._out.ctypes.data

    def warm_up(self, Ts):
        """One doStep on a saved FMU state, then the state restored: the first
        step's one-off costs (imports, JIT caches) are paid before RUNNING."""
        fmu = self.unit.fmu
        state = fmu.getFMUstate()
        try:
            self.outputs()
            self.step(0.0, Ts)
            self.outputs()
        finally:
            fmu.setFMUstate(state)
            fmu.freeFMUstate(state)

    def set_inputs(self, values):
        self._in[:] = values
        s = self.unit.set_real(self.unit.c, self._in_vr, self._n_in, self._in_addr)
        if s:
            self.unit.fail(s, "fmi2SetReal")

    def step(self, t, h):
        s = self.unit.do_step(self.unit.c, t, h, 1)
        if s:
            self.unit.fail(s, "fmi2DoStep", t)

    def outputs(self):
        s = self.unit.get_real(self.unit.c, self._out_vr, self._n_out, self._out_addr)
        if s:
            self.unit.fail(s, "fmi2GetReal")
        return self._out

    def close(self):
        if self.unit is not None:
            self.unit.close()
            self.unit = None


class CorePlantModel:
    """Development stand-in with the FMU's variables: hydroservo.plant.Plant in process.

    Only for developing and testing the link without built FMUs; the bench
    serves the FMUs.
    """

    backend = "core"
    INPUTS = ("u",)
    OUTPUTS = ("x", "v", "p1", "p2", "F")

    def __init__(self, name="HydraulicPlant"):
        from hydroservo.fmu_support import PLANT_RIG_KEYS
        from hydroservo.rig import nominal_rig
        self.name = name
        rig = nominal_rig()
        self.params = {k: rig[k] for k in PLANT_RIG_KEYS}
        self.params.update(dp_lam=0.0, p_floor=0.0, n_sub=0, x0=0.5 * rig["stroke"], v0=0.0,
                           p1_0=0.0, p2_0=0.0)
        from hydroservo.parameters import EFFECTS_OFF
        self.params["dp_lam"] = EFFECTS_OFF["dp_lam"]
        self.params["p_floor"] = EFFECTS_OFF["p_floor"]
        self.defaults = dict(self.params)
        self.plant = None

    def description(self, rate, host, port, heartbeat=None):
        variables = [dcp.SlaveVariable("u", 0, "input", dcp.DataType.float64, "1", 0.0)]
        units = {"x": "m", "v": "m/s", "p1": "Pa", "p2": "Pa", "F": "N"}
        for i, n in enumerate(self.OUTPUTS):
            variables.append(dcp.SlaveVariable(n, 1 + i, "output", dcp.DataType.float64, units[n]))
        for i, (n, v) in enumerate(self.params.items()):
            dt = dcp.DataType.int32 if n == "n_sub" else dcp.DataType.float64
            variables.append(dcp.SlaveVariable(n, 100 + i, "parameter", dt, "", v))
        import uuid
        return dcp.SlaveDescription(f"{self.name}(core)", uuid.uuid5(uuid.NAMESPACE_URL,
                                    f"hydroservo-core:{self.name}"), variables, 1,
                                    int(round(rate)), host, port, heartbeat, [port])

    def instantiate(self, parameters):
        # a new instance: the defaults, then this session's values (nothing of the last)
        self.params = dict(self.defaults)
        self.params.update(parameters or {})

    def initialize(self, Ts, stop_time=None):
        from hydroservo.fmu_support import PLANT_RIG_KEYS
        from hydroservo.parameters import PLANT_INDEX
        from hydroservo.plant import Plant
        from hydroservo.rig import nominal_rig
        rig = nominal_rig().with_values(**{k: self.params[k] for k in PLANT_RIG_KEYS})
        P = rig.plant_vector()
        P[PLANT_INDEX["dp_lam"]] = self.params["dp_lam"]
        P[PLANT_INDEX["p_floor"]] = self.params["p_floor"]
        n_sub = int(self.params["n_sub"]) or None
        self.plant = Plant(P, Ts, n_sub, self.params["x0"], self.params["v0"],
                           self.params["p1_0"] or None, self.params["p2_0"] or None)
        self.Ts = Ts

    def io(self, in_names, out_names):
        self._out_idx = [self.OUTPUTS.index(n) for n in out_names]
        self.u = 0.0

    def warm_up(self, Ts):
        state = self.plant.state
        self.plant.step(self.u)
        self.outputs()
        self.plant.state = state

    def set_inputs(self, values):
        self.u = float(values[0]) if len(values) else 0.0

    def step(self, t, h):
        self.plant.step(self.u)

    def outputs(self):
        o = self.plant.outputs()
        return [float(o[i]) for i in self._out_idx]

    def close(self):
        self.plant = None


def open_plant_model(kind="plant", fmu_dir=None, backend="fmu", log=log_stderr, effects=None):
    """The model a slave serves: ``plant`` = HydraulicPlant.fmu, ``rig`` =
    HydraulicRig.fmu (HydraulicPlant.fmu with a message while the rig FMU
    is not built; with ``effects`` the rig FMU is required)."""
    if backend == "core":
        if effects:
            raise BenchError("hil: --effects needs the HydraulicRig FMU (--backend fmu)")
        return CorePlantModel()
    from bench.fmi.freshness import DEFAULT_FMU_DIR
    d = Path(fmu_dir) if fmu_dir else DEFAULT_FMU_DIR
    name = "HydraulicPlant"
    if kind == "rig":
        if (d / "HydraulicRig.fmu").is_file():
            name = "HydraulicRig"
        elif effects:
            raise BenchError(f"{d / 'HydraulicRig.fmu'}: FMU not found; the rig effects need it "
                             f"(build the FMUs with `python build_fmus.py`)")
        else:
            log(f"{d / 'HydraulicRig.fmu'} is not built yet: serving the nominal plant "
                f"HydraulicPlant.fmu instead (no rig effects)")
    path = d / f"{name}.fmu"
    if not path.is_file():
        raise BenchError(f"{path}: FMU not found (build the FMUs with `python build_fmus.py`, "
                         f"or pass --fmu-dir)")
    model = FmuPlantModel(name, path)
    model.effects = effects_parameters(effects, model) if effects else {}
    return model


def effects_parameters(effects, model):
    """The rig FMU's parameters that switch on ``effects``
    (:func:`bench.emulator.parse_effects`): the effect slots of the plant
    vector, the rig values the effects change (e.g. parameter_error on the
    valve coefficients) and the measurement delay, as a function of the rig
    values the master sets: {name: callable(rig values) -> value}.  Effects
    the rig FMU has no parameter for are refused here, before serving."""
    names = {v.name for v in model.md.modelVariables if v.causality == "parameter"}
    if "pressure_offset" in effects:
        raise BenchError("hil rig --effects: pressure_offset is a transducer offset the "
                         "HydraulicRig FMU does not model")
    if "sensor_delay" in effects and "delay" not in names:
        raise BenchError("hil rig --effects: sensor_delay needs the rig FMU's 'delay' parameter")
    return dict(effects)


def apply_rig_effects(effects, parameters, model):
    """The rig FMU parameters of ``parameters`` (what the master set) with
    ``effects`` switched on, computed as bench.emulator does for `bench record`."""
    from hydroservo.fmu_support import PLANT_RIG_KEYS
    from hydroservo.parameters import EFFECT_KEYS, PLANT_INDEX
    from hydroservo.rig import nominal_rig

    from bench.emulator import apply_effects
    starts = {v.name: v.start for v in model.md.modelVariables if v.causality == "parameter"}
    rig_values = {}
    for k in PLANT_RIG_KEYS:
        value = parameters.get(k, starts.get(k))
        if value is not None:
            rig_values[k] = float(value)
    rig = nominal_rig().with_values(**rig_values)
    P, delay = apply_effects(rig.plant_vector(), effects)
    out = dict(parameters)
    for k in PLANT_RIG_KEYS:
        if k in PLANT_INDEX and k in starts:
            out[k] = float(P[PLANT_INDEX[k]])
    for k in EFFECT_KEYS:
        if k in starts:
            out[k] = float(P[PLANT_INDEX[k]])
    if delay:
        out["delay"] = int(delay)
    return out


# --- the command channel ---------------------------------------------------------------

class InputChannel:
    """Sequence bookkeeping of one incoming DAT_input_output data id.

    Sequence ids are u16; they are unwrapped against the highest one seen.
    Classification of a well-formed PDU: already seen -> duplicate (dropped);
    older than the highest seen -> reordered (dropped: a newer value is
    there), but three such in a row mean the sender restarted or jumped
    back: its id is taken as the newest (``resyncs``); newer than all ->
    taken as the latest value, and counted late when it is older than the
    sample it arrives for.  Lost = ids below the highest (and above the
    lowest) that never arrived (known at the end).
    """

    RESYNC_AFTER = 3

    def __init__(self):
        self.highest = -1
        self.lowest = None
        self.value = None
        self.seen = set()
        self.counts = {"received": 0, "fresh": 0, "duplicates": 0, "reordered": 0, "late": 0,
                       "held": 0, "malformed": 0, "resyncs": 0}
        self.last_new_ns = None
        self.n_new = 0
        self._stale_run = 0

    def _unwrap(self, seq):
        if self.highest < 0 and self.lowest is None:
            return seq
        h = self.highest
        return h + ((seq - h + 0x8000) & 0xFFFF) - 0x8000

    def accept(self, seq, values, now_ns, current):
        """Take a PDU with ``seq``; ``current`` is the index being waited for."""
        self.counts["received"] += 1
        idx = self._unwrap(seq)
        if idx in self.seen:
            self.counts["duplicates"] += 1
            return
        self.seen.add(idx)
        if self.lowest is None or idx < self.lowest:
            self.lowest = idx
        if idx < self.highest:
            self._stale_run += 1
            if self._stale_run < self.RESYNC_AFTER:
                self.counts["reordered"] += 1
                return
            self.counts["resyncs"] += 1
        self._stale_run = 0
        self.highest = idx
        self.value = values
        self.last_new_ns = now_ns
        self.n_new += 1
        if idx < current:
            self.counts["late"] += 1

    def lost(self):
        if self.highest < 0 or self.lowest is None:
            return 0
        lo, hi = self.lowest, self.highest
        return (hi + 1 - lo) - sum(1 for s in self.seen if lo <= s <= hi)

    def report(self):
        out = dict(self.counts)
        out["lost"] = self.lost()
        out["highest_seq"] = self.highest
        return out


class _InputCodec:
    """Decoder of one configured input data id: payload -> values in the
    variables' types, and where they go in the model's input vector."""

    def __init__(self, data_id, positions, vars_by_vr, index):
        self.data_id = data_id
        self.vrs = [positions[p][0] for p in range(len(positions))]
        self.sources = [positions[p][1] for p in range(len(positions))]
        self.struct = struct.Struct("<BHH" + "".join(dcp.TYPE_CODES[s] for s in self.sources))
        self.size = self.struct.size
        self.targets = [index[vars_by_vr[vr].name] for vr in self.vrs]
        self.channel = InputChannel()

    def values(self, data):
        """(seq, values as floats) of a datagram of the right size, or None if not finite."""
        vals = self.struct.unpack(data)
        out = tuple(float(x) for x in vals[3:])
        if not all(map(math.isfinite, out)):
            return vals[1], None
        return vals[1], out


class _OutputCodec:
    def __init__(self, data_id, positions, vars_by_vr, index):
        self.data_id = data_id
        vrs = [positions[p] for p in range(len(positions))]
        self.dtypes = [vars_by_vr[vr].dtype for vr in vrs]
        self.idx = [index[vars_by_vr[vr].name] for vr in vrs]
        self.struct = struct.Struct("<BHH" + "".join(dcp.TYPE_CODES[d] for d in self.dtypes))
        self.ints = [d not in (dcp.DataType.float32, dcp.DataType.float64) for d in self.dtypes]
        self.seq = 0

    def pack(self, y):
        vals = [y[i] for i in self.idx]
        if any(self.ints):
            vals = [int(round(v)) if i else v for v, i in zip(vals, self.ints)]
        data = self.struct.pack(0xF0, self.seq & 0xFFFF, self.data_id, *vals)
        self.seq += 1
        return data


class PeerGone(Exception):
    pass


# --- the slave ---------------------------------------------------------------------------

class DcpPlantSlave:
    """A DCP slave serving one plant model over one UDP socket (not the FMU class
    hydroservo.fmu_support.PlantSlave: this one serves such an FMU over DCP).

    Parameters
    ----------
    model
        The model (:class:`FmuPlantModel`, :class:`CorePlantModel`).
    bind
        (host, port) of the slave's socket (control and data).
    rate
        Sample rate, Hz (the fixed time resolution is 1/rate).
    heartbeat
        Seconds without INF_state after which the slave goes to
        ERROR_HANDLING (declared in its description); None: not monitored.
    release
        Seconds a session waits in ERROR_RESOLVED for STC_reset or
        STC_deregister before the slave goes back to ALIVE by itself.
    master_timeout
        Seconds without any datagram from the master, in any state of a
        session, after which the master is taken as gone and the session
        released (error path, then ALIVE).
    watchdog
        Seconds without a fresh command before the fail-safe u = 0.
    window
        Fraction of Ts to wait for a step's command.
    default_scope
        Lenient: a data id without CFG_scope gets Initialization_Run at
        STC_prepare (off: INCOMPLETE_CONFIG_SCOPE, as DCPLib).
    """

    def __init__(self, model, bind=("127.0.0.1", 0), rate=500.0, heartbeat=None,
                 release=DEFAULT_RELEASE, watchdog=0.05, window=DEFAULT_WINDOW, faults=None,
                 log=log_stderr, spin_ns=None, describe=None, report_path=None,
                 record_steps=False, default_scope=False, master_timeout=DEFAULT_MASTER_TIMEOUT):
        for name, value in (("watchdog", watchdog), ("release", release),
                            ("master-timeout", master_timeout)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise BenchError(f"hil: --{name} {value!r}: must be a positive number of seconds")
        if heartbeat is not None and not (math.isfinite(heartbeat) and heartbeat > 0):
            raise BenchError(f"hil: --heartbeat {heartbeat!r}: must be a positive number of seconds")
        if not (math.isfinite(window) and 0.0 < window <= 1.0):
            raise BenchError(f"hil: --window {window!r}: must be a fraction of Ts in (0, 1]")
        self.model = model
        self.record_steps = record_steps
        self.report_path = report_path
        self.link = dcp.Link(bind, faults=faults)
        self.addr = self.link.addr
        self.desc = model.description(rate, self.addr[0], self.addr[1], heartbeat)
        if describe:
            Path(describe).write_text(dcp.slave_description_xml(self.desc), encoding="utf-8")
        self.vars = self.desc.by_vr()
        self.heartbeat = heartbeat
        self.release = float(release)
        self.master_timeout = float(master_timeout)
        self.watchdog = float(watchdog)
        self.window = float(window)
        self.log = log
        self.spin_ns = spin_ns
        self.reports = []
        self.proto = dcp.SlaveProtocol(self.desc, default_scope)
        self.unattached = 0   # datagrams read while no master is registered
        self._answers = [0.0, 0]  # [start of the second, answers in it] to other senders
        self._reset_session()

    # -- session state
    def _reset_session(self):
        self.link.detach()
        self.proto.state = State.ALIVE
        self.proto.dcp_id = 0
        self.proto.clear()
        self.proto.seq_in = 0
        self.master = None
        self.peers = set()
        self.u_hold = {}
        self.rejected = 0
        self.foreign = 0
        self.malformed = 0
        self.nacks = 0
        self.internal_errors = 0
        self.ended_reason = None
        self.events = []
        self.codecs_in = {}
        self.codecs_out = {}
        self.timing = None
        self.steps_run = 0
        self.failsafe = False
        self.failsafe_steps = 0
        self.watchdog_trips = 0
        self.applied = array("l")
        self._log_counts = {}
        now = time.perf_counter_ns()
        self.last_rx_ns = now
        self.last_state_request_ns = now

    @property
    def state(self):
        return self.proto.state

    @property
    def Ts(self):
        return self.proto.numerator / self.proto.denominator

    def _limited_log(self, key, msg):
        """Log the first five of a kind, then the 10th, 100th, 1000th ... and every 10000th."""
        n = self._log_counts.get(key, 0) + 1
        self._log_counts[key] = n
        if n <= 5 or n % 10000 == 0 or (n < 10000 and str(n).rstrip("0") == "1"):
            self.log(f"{msg} ({n} so far)")

    # -- responses
    def _send(self, data, addr=None):
        self.link.send(data, addr or self.master)

    def _ntf(self, state):
        self.proto.state = state
        self._send(dcp.encode(PduType.NTF_state_changed, sender=self.proto.dcp_id, state_id=state))

    def _error(self, code, msg):
        """The error path: ERROR_HANDLING (fail-safe) -> ERROR_RESOLVED, announced."""
        self.proto.error_code = code
        self.events.append(msg)
        self.log(msg)
        self._ntf(State.ERROR_HANDLING)
        try:
            if self.model_ready:
                self.model.set_inputs(np.zeros(len(self.in_names)))
        except Exception:  # the model may be what failed
            pass
        self._ntf(State.ERROR_RESOLVED)
        self.error_since = time.monotonic()

    model_ready = False
    in_names = ()
    error_since = 0.0

    # -- datagrams
    def handle(self, data, addr, current=-1):
        """Handle one datagram (any PDU, any sender) outside the loop's fast path.

        The sender is checked first (:meth:`_foreign`: nothing of a
        datagram from another address is decoded beyond its type byte).
        Whatever the bytes, this returns: a datagram that raises in the
        checks is counted as an internal error, logged, and takes a
        registered session to the error path (fail-safe)."""
        if self.state != State.ALIVE and addr not in self.peers:
            self._foreign(data, addr)
            return
        try:
            self._handle(data, addr, current)
        except Exception as exc:  # noqa: BLE001 - no datagram may end the slave
            self.internal_errors += 1
            what = f"0x{data[0]:02X}" if data else "empty"
            msg = (f"internal error on a datagram (type {what}, {len(data)} bytes) from "
                   f"{_addr(addr)}: {type(exc).__name__}: {exc}")
            self._limited_log("internal", msg)
            if self.state not in (State.ALIVE, State.ERROR_HANDLING, State.ERROR_RESOLVED):
                self._error(Error.PROTOCOL_ERROR_GENERIC, msg)

    def _handle(self, data, addr, current):
        now = time.perf_counter_ns()
        try:
            pdu = dcp.decode(data)
        except dcp.MalformedPdu as exc:
            if self.state == State.ALIVE:
                self.unattached += 1
            if exc.header is not None:
                v = self.proto.check_malformed(exc.header)
                self._answer(v, exc.header[1], addr, str(exc))
                return
            self.malformed += 1
            self._limited_log("malformed", f"malformed datagram from {_addr(addr)} dropped ({exc})")
            return
        if pdu.type == PduType.DAT_input_output:
            if self.state == State.ALIVE:
                self.unattached += 1
                return
            self._data(pdu, addr, now, current)
            return
        if self.state == State.ALIVE and pdu.type != PduType.STC_register:
            self.unattached += 1
        if pdu.type in _TO_MASTERS or "receiver" not in pdu.fields:
            if self.state != State.ALIVE:
                self.rejected += 1
            self._limited_log("to-master", f"{pdu.type.name} from {_addr(addr)} dropped: a "
                              f"response or notification, not a PDU for a slave")
            return
        self.last_rx_ns = now
        v = self.proto.check(pdu)
        if v.action == "info":
            if pdu.type == PduType.INF_state:
                self.last_state_request_ns = now
                self._send(dcp.encode(PduType.RSP_state_ack, resp_seq=pdu.seq, sender=v.sender,
                                      state_id=self.state), addr)
            else:
                self._send(dcp.encode(PduType.RSP_error_ack, resp_seq=pdu.seq, sender=v.sender,
                                      error=self.proto.error_code), addr)
            return
        if v.action == "ack" and pdu.type == PduType.STC_register:
            self._registered(pdu, addr)
        self._answer(v, pdu.seq, addr, pdu.type.name)
        if v.action == "ack":
            self._act(pdu)
            # silence counts from the end of our work (nothing was read meanwhile)
            self.last_rx_ns = self.last_state_request_ns = time.perf_counter_ns()

    def _answer(self, v, seq, addr, what):
        if v.action == "drop":
            self.rejected += 1
            self._limited_log("drop", f"{what} from {_addr(addr)} dropped: {v.reason}")
        elif v.action == "ack":
            self._send(dcp.encode(PduType.RSP_ack, resp_seq=seq, sender=v.sender), addr)
        elif v.action == "nack":
            if self.state != State.ALIVE:
                self.nacks += 1
            self._send(dcp.encode(PduType.RSP_nack, resp_seq=seq, sender=v.sender,
                                  exp_seq=v.exp_seq, error=v.error), addr)
            self.log(f"{what} seq {seq} from {_addr(addr)} refused: {v.error.name}"
                     + (f" ({v.reason})" if v.reason else ""))

    def _foreign(self, data, addr):
        """A datagram from an address that is not the registered master's (nor
        one of its output targets): counted; STC_register is refused (busy)
        and INF_state answered, at most FOREIGN_ANSWERS_PER_S a second;
        everything else is dropped without being decoded."""
        self.foreign += 1
        ptype = data[0] if data else None
        if ptype in _FOREIGN_ANSWERED and self._may_answer_foreign():
            try:
                pdu = dcp.decode(data)
            except dcp.MalformedPdu:
                pdu = None
            if pdu is not None and pdu.type == PduType.STC_register:
                self.log(f"STC_register from {_addr(addr)} refused: busy, serving the master "
                         f"{_addr(self.master)} (state {self.state.name})")
                self._send(dcp.encode(PduType.RSP_nack, resp_seq=pdu.seq, sender=pdu.receiver,
                                      exp_seq=(pdu.seq + 1) & 0xFFFF,
                                      error=Error.PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE),
                           addr)
                return
            if pdu is not None and pdu.type == PduType.INF_state:
                self._send(dcp.encode(PduType.RSP_state_ack, resp_seq=pdu.seq,
                                      sender=self.proto.dcp_id, state_id=self.state), addr)
                return
        self._limited_log("foreign", f"datagram from {_addr(addr)} dropped: not the master "
                          f"({_addr(self.master)})")

    def _may_answer_foreign(self):
        now = time.monotonic()
        window = self._answers
        if now - window[0] >= 1.0:
            window[0], window[1] = now, 0
        if window[1] >= FOREIGN_ANSWERS_PER_S:
            return False
        window[1] += 1
        return True

    def _registered(self, pdu, addr):
        before = self.unattached
        self._reset_session()
        self.unattached_before = before
        self.unattached = 0
        self.proto.registered(pdu)
        self.master = addr
        self.peers = {addr}
        self.link.attach(addr)   # the master's datagrams in a kernel queue of their own
        self.log(f"registered by master {_addr(addr)} (DCP id {pdu.receiver})")

    # -- transitions (after the RSP_ack)
    def _act(self, pdu):
        t, proto = pdu.type, self.proto
        if t == PduType.STC_register:
            self._ntf(State.CONFIGURATION)
            return
        if t.name.startswith("CFG_"):
            proto.apply(pdu)
            if t == PduType.CFG_target_network_information:
                self.peers.add((dcp.u32_to_ip(pdu.ip), pdu.port))
            elif t == PduType.CFG_clear:
                self.peers = {self.master}
            return
        try:
            if t == PduType.STC_deregister:
                self._ntf(State.ALIVE)
                proto.apply(pdu)
                self.log("deregistered")
            elif t == PduType.STC_reset:
                proto.apply(pdu)
                self._close_model()
                self.peers = {self.master}
                self._ntf(State.CONFIGURATION)
            elif t == PduType.STC_prepare:
                self._ntf(State.PREPARING)
                self._ntf(State.PREPARED)
            elif t == PduType.STC_configure:
                self._ntf(State.CONFIGURING)
                self._configure()
                if self.state == State.CONFIGURING:
                    self._ntf(State.CONFIGURED)
            elif t == PduType.STC_initialize:
                self._ntf(State.INITIALIZING)
                self.model.initialize(self.Ts, None)
                self._apply_held()
                self.model.warm_up(self.Ts)
                if self.state == State.INITIALIZING:
                    self._ntf(State.INITIALIZED)
            elif t == PduType.STC_send_outputs:
                self._ntf(State.SENDING_I)
                y = self.model.outputs()
                for data_id in proto.config.initialization_ids(self.codecs_out):
                    c = self.codecs_out[data_id]
                    self.link.send_data(c.pack(y), c.seq - 1, self.targets[data_id])
                self._ntf(State.CONFIGURED)
            elif t == PduType.STC_run:
                if self.state == State.CONFIGURED:
                    self._ntf(State.SYNCHRONIZING)
                    self._ntf(State.SYNCHRONIZED)
                else:
                    self._run_start = pdu.start_time
                    self._ntf(State.RUNNING)
            elif t == PduType.STC_stop:
                self._ntf(State.STOPPING)
                self._ntf(State.STOPPED)
        except BenchError as exc:
            self._error(Error.PROTOCOL_ERROR_GENERIC, f"{t.name} failed: {exc}")

    def _parameters(self):
        out = {}
        for vr, (src, raw) in self.proto.config.parameters.items():
            v = self.vars[vr]
            value = dcp.decode_value(src, raw)
            out[v.name] = float(value) if v.dtype in (dcp.DataType.float32,
                                                      dcp.DataType.float64) else int(value)
        effects = getattr(self.model, "effects", None)
        if effects:
            from bench.hil.plant_slave import apply_rig_effects
            out = apply_rig_effects(effects, out, self.model)
        return out

    def _configure(self):
        """STC_configure: the model instantiated with the parameters, the I/O laid out."""
        c = self.proto.config
        self.model.instantiate(self._parameters())
        in_vrs = sorted({vr for pos in c.inputs.values() for vr, _ in pos.values()})
        out_vrs = sorted({vr for pos in c.outputs.values() for vr in pos.values()})
        self.in_names = [self.vars[vr].name for vr in in_vrs]
        self.out_names = [self.vars[vr].name for vr in out_vrs]
        in_index = {n: i for i, n in enumerate(self.in_names)}
        out_index = {n: i for i, n in enumerate(self.out_names)}
        self.codecs_in = {d: _InputCodec(d, pos, self.vars, in_index)
                          for d, pos in sorted(c.inputs.items())}
        self.codecs_out = {d: _OutputCodec(d, pos, self.vars, out_index)
                           for d, pos in sorted(c.outputs.items())}
        self.targets = {d: (dcp.u32_to_ip(ip), port) for d, (ip, port) in c.targets.items()}
        self.model.io(self.in_names, self.out_names)
        self.u = np.array([float(self.vars[vr].start or 0.0) for vr in in_vrs])
        self.model_ready = True

    def _apply_held(self):
        for data_id, values in self.u_hold.items():
            codec = self.codecs_in[data_id]
            for j, x in zip(codec.targets, values):
                self.u[j] = x
        if self.model_ready:
            self.model.set_inputs(self.u)

    def _data(self, pdu, addr, now, current):
        codec = self.codecs_in.get(pdu.data_id)
        if self.state not in dcp.DATA_STATES or codec is None:
            self.malformed += 1   # DCPLib drops it silently; here it is counted
            self._limited_log("data", f"DAT_input_output data id {pdu.data_id} from {_addr(addr)} "
                              f"dropped: not a configured input (state {self.state.name})")
            return
        if 5 + len(pdu.payload) != codec.size:
            codec.channel.counts["malformed"] += 1
            self.malformed += 1
            self._limited_log("malformed", f"DAT_input_output of {5 + len(pdu.payload)} bytes "
                              f"from {_addr(addr)} dropped (data id {pdu.data_id} takes "
                              f"{codec.size})")
            return
        seq, values = codec.values(bytes([0xF0]) + struct.pack("<HH", pdu.seq, pdu.data_id)
                                   + pdu.payload)
        if values is None:
            codec.channel.counts["malformed"] += 1
            self.malformed += 1
            self._limited_log("malformed", f"non-finite command from {_addr(addr)} dropped")
            return
        self.last_rx_ns = now
        if self.state == State.RUNNING:
            codec.channel.accept(seq, values, now, current)
        else:
            self.u_hold[pdu.data_id] = values
            if self.model_ready and self.state in (State.CONFIGURED, State.INITIALIZED,
                                                   State.SYNCHRONIZED):
                codec.channel.value = values

    def _close_model(self):
        self.model_ready = False
        try:
            self.model.close()
        except Exception as exc:  # teardown must not hide the report
            self.log(f"closing the FMU: {exc}")

    # -- serving
    def serve(self, sessions=1, idle=None):
        """Serve ``sessions`` masters one after the other (0: for ever).
        ``idle``: give up after that many seconds without a master (None: wait)."""
        done = 0
        hb = (f", heartbeat {self.heartbeat:g} s" if self.heartbeat else
              ", no heartbeat monitoring")
        self.log(f"{self.desc.name} ({self.model.backend}) listening on "
                 f"{self.addr[0]}:{self.addr[1]} (DCP 1.0 UDP_IPv4, soft real time, "
                 f"Ts = {self.Ts * 1e3:g} ms{hb})")
        while sessions == 0 or done < sessions:
            t_wait = time.monotonic()
            while self.state == State.ALIVE:
                pkt = self.link.recv(0.5)
                if pkt is not None:
                    self.handle(*pkt)
                elif idle is not None and time.monotonic() - t_wait > idle:
                    self.log(f"no master registered within {idle:g} s: exiting")
                    return self.reports
            report = self._session()
            if self.link.faults is not None:
                report["faults"] = dict(self.link.faults.counts)
            self.reports.append(report)
            if self.report_path:
                write_reports(self.report_path, self.reports)
            done += 1
        return self.reports

    def _session(self):
        """From registration to deregistration (or the release of an abandoned session)."""
        ended = "deregistered"
        hb_ns = int(self.heartbeat * 1e9) if self.heartbeat else None
        while self.state != State.ALIVE:
            if self.state == State.RUNNING:
                try:
                    self._run()
                except BenchError as exc:   # a failed FMU call: the error path, not a crash
                    self.timing.wall_end_ns = self.timing.wall_end_ns or time.perf_counter_ns()
                    self._error(Error.PROTOCOL_ERROR_GENERIC, f"run failed: {exc}")
                continue
            pkt = self.link.recv(0.05)
            if pkt is not None:
                self.handle(*pkt)
            st = self.state
            if hb_ns and st not in (State.ALIVE, State.ERROR_HANDLING, State.ERROR_RESOLVED) and \
                    time.perf_counter_ns() - self.last_state_request_ns > hb_ns:
                self._error(Error.PROTOCOL_ERROR_HEARTBEAT_MISSED,
                            f"heartbeat missed: no INF_state from {_addr(self.master)} for "
                            f"{self.heartbeat:g} s in state {st.name}: ERROR_HANDLING, "
                            f"fail-safe u = 0")
            silent = (time.perf_counter_ns() - self.last_rx_ns) * 1e-9
            if st == State.ERROR_RESOLVED and silent > self.release:
                ended = (f"master {_addr(self.master)} gone: no STC_reset or STC_deregister "
                         f"within {self.release:g} s in ERROR_RESOLVED; session released "
                         f"(back to ALIVE)")
                self.log(ended)
                self._ntf(State.ALIVE)
            elif st != State.ALIVE and silent > self.master_timeout:
                self._master_gone(st)
        ended = self.ended_reason or ended
        if self.proto.error_code != Error.NONE and ended == "deregistered":
            ended = f"deregistered after {self.proto.error_code.name}"
        report = self.session_report(ended)
        self.log(self.format_report(report))
        self._close_model()
        master = self.master
        self._reset_session()
        report["master"] = master
        return report

    def _master_gone(self, state, t=None):
        """The master sent nothing for master_timeout s: the error path, then ALIVE."""
        at = f" at t = {t:.3f} s" if t is not None else ""
        ended = (f"master {_addr(self.master)} gone: nothing from it for "
                 f"{self.master_timeout:g} s in state {state.name}{at} (--master-timeout); "
                 f"fail-safe u = 0, session released (back to ALIVE)")
        if state not in (State.ERROR_HANDLING, State.ERROR_RESOLVED):
            self._error(Error.PROTOCOL_ERROR_HEARTBEAT_MISSED, ended)
        else:
            self.events.append(ended)
            self.log(ended)
        self._ntf(State.ALIVE)
        self.ended_reason = ended

    def _run(self):
        """The paced loop of RUNNING (see the module docstring)."""
        model, link = self.model, self.link
        Ts = self.Ts
        pacer = Pacer(Ts, **({"spin_ns": self.spin_ns} if self.spin_ns is not None else {}))
        timing = self.timing = Timing(Ts, 16384)
        clock = time.perf_counter_ns
        window_ns = int(self.window * Ts * 1e9)
        drain_ns = int(DRAIN_FRACTION * Ts * 1e9)
        watchdog_ns = int(self.watchdog * 1e9)
        gone_ns = int(self.master_timeout * 1e9)
        hb_ns = int(self.heartbeat * 1e9) if self.heartbeat else None
        cfg = self.proto.config
        outs = [(self.codecs_out[d], self.targets[d]) for d in cfg.running_ids(self.codecs_out)]
        ins = [self.codecs_in[d] for d in sorted(self.codecs_in)]
        primary = ins[0] if ins else None
        ch = primary.channel if primary else InputChannel()
        in_size = primary.size if primary else -1
        in_id = primary.data_id if primary else -1
        unpack = primary.struct.unpack if primary else None
        peers = self.peers
        u = self.u
        self._apply_held()
        for c in ins:
            if c.data_id in self.u_hold:
                c.channel.value = self.u_hold[c.data_id]
        failsafe_u = np.zeros(len(u))
        start = getattr(self, "_run_start", 0)
        t_start = time.time()
        while start and time.time() < start and self.state == State.RUNNING:
            if time.time() - t_start > dcp.MAX_START_DELAY:
                break
            pkt = link.recv(min(0.05, max(0.0, start - time.time())))
            if pkt is not None:
                self.handle(*pkt)
            if (time.perf_counter_ns() - self.last_rx_ns) > gone_ns:
                self._master_gone(State.RUNNING)
        if self.state != State.RUNNING:
            return
        offset = None
        self.log(f"running: {self.in_names} in (data ids {sorted(self.codecs_in)}), "
                 f"{self.out_names} out (data ids {[c.data_id for c, _ in outs]}) to "
                 f"{', '.join(sorted({_addr(a) for _, a in outs})) or 'nobody'}")
        k = 0
        recv = link.recv
        with quiet_gc():
            t0 = pacer.start()
            timing.wall_start_ns = t0
            ch.last_new_ns = t0
            for c in ins:
                c.channel.last_new_ns = t0
            self.last_rx_ns = t0
            while self.state == State.RUNNING:
                check_interrupt()   # a SIGINT/SIGTERM an FMU's Python code swallowed
                now, late = pacer.wait(k)
                t = k * Ts
                y = model.outputs()
                for c, target in outs:
                    link.send_data(c.pack(y), c.seq - 1, target)
                c1 = clock()
                compute = c1 - now
                cmd_deadline = pacer.deadline(k) + window_ns
                want = k + offset if offset is not None else None
                n_new = ch.n_new
                drain_end = None
                # until the command is in: read up to the command deadline; then drain
                # what is queued for at most drain_ns (time-bounded, whatever the rate)
                while True:
                    waiting = primary is not None and (ch.highest < want if want is not None
                                                       else ch.n_new == n_new)
                    c_now = clock()
                    if waiting:
                        rest = cmd_deadline - c_now
                        if rest <= 0:
                            break
                    else:
                        if drain_end is None:
                            drain_end = c_now + drain_ns
                        elif c_now >= drain_end:
                            break
                        rest = 0
                    pkt = recv(rest * 1e-9)
                    if pkt is None:
                        if waiting:
                            continue
                        break
                    data, addr = pkt
                    if addr not in peers:
                        self._foreign(data, addr)
                        continue
                    if len(data) == in_size and data[0] == 0xF0:
                        vals = unpack(data)
                        if vals[2] == in_id and all(map(math.isfinite, vals[3:])):
                            r = clock()
                            self.last_rx_ns = r
                            ch.accept(vals[1], vals[3:], r, want if want is not None else -1)
                            continue
                    self.handle(data, addr, want if want is not None else -1)
                    if self.state != State.RUNNING:
                        break
                if self.state != State.RUNNING:
                    break
                c2 = clock()
                if (ch.highest >= want) if want is not None else ch.n_new > n_new:
                    ch.counts["fresh"] += 1
                else:
                    ch.counts["held"] += 1
                if ch.n_new > n_new and (offset is None or abs(ch.highest - (k + offset)) > 50):
                    offset = ch.highest - k   # the first command, or the master's ids jumped
                for c in ins:
                    if c.channel.value is not None:
                        for j, x in zip(c.targets, c.channel.value):
                            u[j] = x
                if c2 - ch.last_new_ns > watchdog_ns and primary is not None:
                    if not self.failsafe:
                        self.failsafe = True
                        self.watchdog_trips += 1
                        msg = (f"watchdog: no command for {(c2 - ch.last_new_ns) * 1e-6:.1f} ms "
                               f"at t = {t:.3f} s: fail-safe u = 0 applied")
                        self.events.append(msg)
                        self.log(msg)
                    model.set_inputs(failsafe_u)
                    self.failsafe_steps += 1
                else:
                    if self.failsafe:
                        self.failsafe = False
                        msg = f"commands resumed at t = {t:.3f} s: fail-safe released"
                        self.events.append(msg)
                        self.log(msg)
                    model.set_inputs(u)
                if c2 - self.last_rx_ns > gone_ns:
                    timing.wall_end_ns = clock()
                    self.steps_run = k
                    self._master_gone(State.RUNNING, t)
                    break
                if hb_ns and c2 - self.last_state_request_ns > hb_ns:
                    timing.wall_end_ns = clock()
                    self.steps_run = k
                    self._error(Error.PROTOCOL_ERROR_HEARTBEAT_MISSED,
                                f"heartbeat missed: no INF_state from {_addr(self.master)} for "
                                f"{self.heartbeat:g} s at t = {t:.3f} s: ERROR_HANDLING, run "
                                f"ended, valve held at u = 0 (fail-safe)")
                    break
                model.step(t, Ts)
                self.applied.append(-1 if self.failsafe else
                                    (ch.highest if ch.value is not None else -2))
                end = clock()
                compute += end - c2
                timing.add(late, compute, end - now, end > pacer.deadline(k + 1))
                k += 1
        for _, target in outs:
            link.flush(target)
        if timing.wall_end_ns is None:
            timing.wall_end_ns = clock()
        self.steps_run = max(self.steps_run, k)

    # -- reports
    def session_report(self, ended):
        ins = [self.codecs_in[d] for d in sorted(self.codecs_in)]
        commands = ins[0].channel.report() if ins else InputChannel().report()
        commands["malformed"] = self.malformed
        r = {"slave": self.desc.name, "backend": self.model.backend, "ended": ended,
             "commands": commands,
             "inputs": {str(c.data_id): c.channel.report() for c in ins},
             "outputs_sent": {str(d): c.seq for d, c in self.codecs_out.items()},
             "rejected_control": self.rejected, "foreign": self.foreign,
             "malformed": self.malformed, "nacks": self.nacks,
             "internal_errors": self.internal_errors, "master_timeout_s": self.master_timeout,
             "before_register": getattr(self, "unattached_before", 0),
             "error_code": self.proto.error_code.name,
             "heartbeat_s": self.heartbeat,
             "watchdog": {"timeout_s": self.watchdog, "trips": self.watchdog_trips,
                          "failsafe_steps": self.failsafe_steps},
             "events": list(self.events), "steps": self.steps_run,
             "window": self.window, "timing": self.timing.summary() if self.timing else None}
        if self.record_steps:
            # per step: the index of the command applied (-1 fail-safe u = 0, -2 none yet: u = 0)
            r["applied"] = self.applied.tolist()
        return r

    @staticmethod
    def format_report(r):
        c = r["commands"]
        lines = [f"session ended ({r['ended']}): {r['steps']} steps",
                 f"  commands: received {c['received']}, fresh {c['fresh']}, held {c['held']}, "
                 f"late {c['late']}, lost {c['lost']}, duplicates {c['duplicates']}, "
                 f"reordered {c['reordered']}, malformed {r['malformed']}",
                 f"  from other senders {r['foreign']}, refused control PDUs {r['nacks']}, "
                 f"internal errors {r.get('internal_errors', 0)}",
                 f"  watchdog ({r['watchdog']['timeout_s'] * 1e3:g} ms): {r['watchdog']['trips']} "
                 f"trip(s), {r['watchdog']['failsafe_steps']} fail-safe step(s)"]
        if r["timing"]:
            lines.append(format_summary(r["timing"], "  plant timing"))
        return "\n".join(lines)


def write_reports(path, reports):
    """The session reports as JSON (atomically: a reader never sees half a file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(reports, indent=2, default=str) + "\n", encoding="utf-8")
    tmp.replace(path)
