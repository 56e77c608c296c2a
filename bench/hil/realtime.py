"""Wall-clock pacing of a fixed-step loop, and its timing statistics.

FMI 2 has no real-time semantics: a hardware-in-the-loop side runs a
fixed-step loop paced by the wall clock.  :class:`Pacer` keeps an
*absolute* schedule, ``deadline_k = t0 + k*Ts`` on ``time.perf_counter_ns``
(no drift: a late step does not shift the next deadline).  It sleeps until
``spin`` before the deadline (the OS wake-up jitter is a few hundred us),
then busy-waits the rest.  A step that starts after its deadline is not
skipped: the loop catches up (soft real time, the misses are counted).

:class:`Timing` records, per step, the *start lateness* (wake-up time minus
deadline), the *compute time* (the step's own work: FMU calls, encoding,
sending; not the time spent waiting for the peer) and the *busy time*
(wake-up to end of the step, waiting included); a step *overruns* when it
ends after the next deadline.  :meth:`Timing.summary` gives p50/p99/max and
counts, and the real-time factor: simulated time over wall time (1.0 for a
loop that keeps up; below 1 when it falls behind).
"""
import gc
import math
import os
import time

import numpy as np

__all__ = ["SPIN_NS", "Pacer", "Timing", "format_summary", "lateness_histogram",
           "lateness_histogram_from_summaries", "quiet_gc", "set_realtime_priority",
           "realtime_priority"]

#: Default busy-wait before each deadline, ns.
SPIN_NS = 300_000


class Pacer:
    """Absolute schedule ``t0 + k*Ts``: :meth:`wait` returns at deadline k."""

    def __init__(self, Ts, spin_ns=SPIN_NS):
        self.Ts = float(Ts)
        self.period_ns = int(round(self.Ts * 1e9))
        self.spin_ns = int(spin_ns)
        self.t0_ns = None

    def start(self, t0_ns=None):
        """Set the schedule's origin (default: now)."""
        self.t0_ns = time.perf_counter_ns() if t0_ns is None else int(t0_ns)
        return self.t0_ns

    def deadline(self, k):
        return self.t0_ns + k * self.period_ns

    def wait(self, k):
        """Sleep then spin until deadline k; returns (now_ns, lateness_ns)."""
        clock = time.perf_counter_ns
        target = self.t0_ns + k * self.period_ns
        now = clock()
        rest = target - now - self.spin_ns
        if rest > 0:
            time.sleep(rest * 1e-9)
        now = clock()
        while now < target:
            now = clock()
        return now, now - target


class Timing:
    """Per-step timing of one paced run (arrays grown as needed), ns."""

    def __init__(self, Ts, capacity=1024):
        self.Ts = float(Ts)
        self.period_ns = int(round(self.Ts * 1e9))
        self.n = 0
        self._late = np.zeros(capacity, np.int64)
        self._compute = np.zeros(capacity, np.int64)
        self._busy = np.zeros(capacity, np.int64)
        self._overrun = np.zeros(capacity, np.bool_)
        self.wall_start_ns = None
        self.wall_end_ns = None
        self.load_start = _loadavg()

    def _grow(self):
        cap = 2 * len(self._late)
        for name in ("_late", "_compute", "_busy", "_overrun"):
            a = getattr(self, name)
            b = np.zeros(cap, a.dtype)
            b[:len(a)] = a
            setattr(self, name, b)

    def add(self, lateness_ns, compute_ns, busy_ns, overrun):
        if self.n == len(self._late):
            self._grow()
        i = self.n
        self._late[i] = lateness_ns
        self._compute[i] = compute_ns
        self._busy[i] = busy_ns
        self._overrun[i] = overrun
        self.n = i + 1

    @property
    def lateness(self):
        return self._late[:self.n]

    @property
    def compute(self):
        return self._compute[:self.n]

    @property
    def busy(self):
        return self._busy[:self.n]

    @property
    def overruns(self):
        return self._overrun[:self.n]

    def histogram(self):
        """{edges_us, counts} of the start lateness (log bins, for plots of JSON reports)."""
        return {"edges_us": HIST_EDGES_US.tolist(),
                "counts": _hist(self.lateness / 1000.0).tolist()}

    def summary(self):
        """Figures of the run: µs percentiles, counts, real-time factor, load."""
        n = self.n
        out = {"steps": n, "Ts_us": self.Ts * 1e6}
        for name, arr in (("lateness", self.lateness), ("compute", self.compute),
                          ("busy", self.busy)):
            if n:
                us = arr / 1000.0
                out[name] = {"p50_us": float(np.percentile(us, 50)),
                             "p99_us": float(np.percentile(us, 99)),
                             "max_us": float(us.max()), "mean_us": float(us.mean())}
            else:
                out[name] = {"p50_us": math.nan, "p99_us": math.nan, "max_us": math.nan,
                             "mean_us": math.nan}
        ov = int(self.overruns.sum())
        out["overruns"] = ov
        out["overrun_share"] = ov / n if n else 0.0
        late_steps = int((self.lateness > self.period_ns).sum()) if n else 0
        out["starts_late_by_a_period"] = late_steps
        wall = None
        if self.wall_start_ns is not None and self.wall_end_ns is not None:
            wall = (self.wall_end_ns - self.wall_start_ns) * 1e-9
        out["wall_s"] = wall
        out["sim_s"] = n * self.Ts
        out["rt_factor"] = (n * self.Ts / wall) if wall else math.nan
        mean_c = out["compute"]["mean_us"]
        out["headroom"] = (self.Ts * 1e6 / mean_c) if n and mean_c > 0 else math.nan
        out["lateness_hist"] = self.histogram()
        out["loadavg_start"] = self.load_start
        out["loadavg_end"] = _loadavg()
        out["cpus"] = os.cpu_count()
        return out


#: Bin edges of the stored lateness histogram, us (log-spaced, 0.1 us .. 1 s).
HIST_EDGES_US = np.concatenate(([0.0], np.logspace(-1, 6, 71)))


def _hist(us):
    counts, _ = np.histogram(np.clip(us, 0.0, HIST_EDGES_US[-1]), bins=HIST_EDGES_US)
    return counts


def _loadavg():
    try:
        return tuple(round(x, 2) for x in os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        return None


def format_summary(s, title="timing"):
    """A text block of :meth:`Timing.summary`."""
    def row(name, d):
        return (f"  {name:<14} p50 {d['p50_us']:8.1f} us   p99 {d['p99_us']:8.1f} us   "
                f"max {d['max_us']:9.1f} us   mean {d['mean_us']:8.1f} us")
    lines = [f"{title}: {s['steps']} steps at Ts = {s['Ts_us']:.0f} us",
             row("start lateness", s["lateness"]),
             row("compute", s["compute"]),
             row("busy (+wait)", s["busy"]),
             f"  overruns       {s['overruns']} ({100 * s['overrun_share']:.3f} % of steps; a step "
             f"overruns when it ends after the next deadline)",
             f"  real-time factor {s['rt_factor']:.4f} (simulated {s['sim_s']:.3f} s / wall "
             f"{(s['wall_s'] or math.nan):.3f} s); compute headroom Ts/mean {s['headroom']:.1f}x",
             f"  load average {s['loadavg_start']} at start, {s['loadavg_end']} at end "
             f"({s['cpus']} CPUs, shared)"]
    return "\n".join(lines)


def lateness_histogram_from_summaries(path, summaries, title="HIL start lateness"):
    """PNG of the stored lateness histograms of :meth:`Timing.summary` dicts
    (``{label: summary}``), log-log."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, s in summaries.items():
        h = s.get("lateness_hist")
        if not h:
            continue
        edges = np.asarray(h["edges_us"])
        counts = np.asarray(h["counts"], float)
        centers = np.sqrt(np.maximum(edges[:-1], 0.05) * edges[1:])
        la = s["lateness"]
        ax.step(centers, np.where(counts > 0, counts, np.nan), where="mid",
                label=f"{label}: p50 {la['p50_us']:.0f} / p99 {la['p99_us']:.0f} / "
                      f"max {la['max_us']:.0f} us")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("start lateness, us")
    ax.set_ylabel("steps")
    ax.axvline(200.0, color="grey", linestyle=":", linewidth=1)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def lateness_histogram(path, timings, title="HIL start lateness"):
    """PNG histogram of start lateness; ``timings`` = {label: Timing}."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    top = 1.0
    for tm in timings.values():
        us = tm.lateness / 1000.0
        if len(us) == 0:
            continue
        top = max(top, float(np.percentile(us, 99.9)) * 1.2)
    bins = np.linspace(0.0, top, 80)
    for label, tm in timings.items():
        us = np.clip(tm.lateness / 1000.0, 0.0, top)
        if len(us):
            s = tm.summary()["lateness"]
            ax.hist(us, bins=bins, histtype="step", linewidth=1.5,
                    label=f"{label}: p50 {s['p50_us']:.0f} / p99 {s['p99_us']:.0f} / "
                          f"max {s['max_us']:.0f} us")
    ax.set_yscale("log")
    ax.set_xlabel("start lateness, us (clipped at the 99.9th percentile x 1.2)")
    ax.set_ylabel("steps")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


class quiet_gc:
    """Context manager: no cyclic garbage collection during a timed loop
    (a collection is a multi-ms pause); collected once at the end."""

    def __init__(self, collect=True):
        self.collect = collect

    def __enter__(self):
        self.was = gc.isenabled()
        if self.collect:
            gc.collect()
        gc.disable()
        return self

    def __exit__(self, *exc):
        if self.was:
            gc.enable()
        return False


def set_realtime_priority(priority):
    """Opt-in: run this process under SCHED_FIFO at ``priority`` (1..99; needs
    root or CAP_SYS_NICE).  The loop sleeps most of each period, and the
    kernel's RT throttling keeps 5 % of every core for others, so the other
    jobs on a shared machine are not locked out.  Returns a description."""
    if not priority:
        return "normal scheduling (SCHED_OTHER)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (AttributeError, PermissionError, OSError) as exc:
        raise PermissionError(f"cannot set SCHED_FIFO priority {priority} ({exc})") from None
    return f"SCHED_FIFO priority {int(priority)}"


class realtime_priority:
    """Context manager: SCHED_FIFO at ``priority`` for the block (0: unchanged),
    the previous policy restored afterwards.  ``ok`` tells whether it took."""

    def __init__(self, priority):
        self.priority = int(priority or 0)
        self.ok = False

    def __enter__(self):
        if self.priority:
            try:
                self.old = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self.ok = True
            except (AttributeError, PermissionError, OSError):
                self.ok = False
        return self

    def __exit__(self, *exc):
        if self.ok:
            os.sched_setscheduler(0, self.old[0], self.old[1])
        return False
