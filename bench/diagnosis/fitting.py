"""Output-error least squares of a candidate over replay windows.

Residuals are the scaled differences between measured and replayed x, p1,
p2 (:mod:`replay`); the Jacobian is by forward differences, all perturbed
parameter sets replayed in one parallel batch.  Effect parameters start from
the best point of a small grid (replayed in one batch too), so a lightly
damped mode or a slow valve is not missed by a local search.
"""
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .candidates import plant_vector
from .replay import gap, predict, project, residuals


@dataclass
class Fit:
    """A fitted candidate."""

    candidate: object
    names: list
    values: np.ndarray
    delay: int
    train_gap: float
    nfev: int

    def P(self, P0):
        return plant_vector(P0, self.candidate, self.values)

    def params(self, free):
        """{name: value} of the candidate's parameters (physical units)."""
        return {f.name: float(v) for f, v in zip(free, self.values)}


class Objective:
    """Scaled residuals of a candidate as a function of its active z-parameters.

    ``active`` selects the free parameters being fitted; the others stay at
    ``z_all`` (so an effect can first be fitted alone, then jointly).
    """

    def __init__(self, win, P0, candidate, free, delay, z_all, active, S=None):
        self.win, self.P0, self.cand, self.free, self.delay = win, P0, candidate, free, delay
        self.S = S
        self.z_all = np.array(z_all, dtype=float)
        self.active = np.asarray(active, dtype=int)
        self.nfev = 0

    def full(self, z):
        zf = self.z_all.copy()
        zf[self.active] = z
        return zf

    def values(self, z):
        zf = self.full(z)
        return np.array([f.from_z(zi) for f, zi in zip(self.free, zf)])

    def batch(self, Z):
        Ps = np.stack([plant_vector(self.P0, self.cand, self.values(z)) for z in Z])
        self.nfev += len(Z)
        pred = predict(self.win, Ps, [self.delay] * len(Z), self.cand.n_sub)
        return project(residuals(self.win, pred), self.S).reshape(len(Z), -1)

    def fun(self, z):
        return self.batch([z])[0]

    def jac(self, z):
        n = len(z)
        free = [self.free[i] for i in self.active]
        h = np.array([1e-3 if f.log else 1e-3 * max(abs(zi), 1e-2) for f, zi in zip(free, z)])
        Z = [z] + [z + h[i] * np.eye(n)[i] for i in range(n)]
        R = self.batch(Z)
        return ((R[1:] - R[0]) / h[:, None]).T

    def solve(self, max_nfev):
        lo = np.array([self.free[i].z_bounds[0] for i in self.active])
        hi = np.array([self.free[i].z_bounds[1] for i in self.active])
        pad = 1e-9 * (hi - lo)
        z0 = np.clip(self.z_all[self.active], lo + pad, hi - pad)
        sol = least_squares(self.fun, z0, jac=self.jac, bounds=(lo, hi), method="trf",
                            x_scale="jac", max_nfev=max_nfev, ftol=1e-4, xtol=1e-4)
        self.z_all = self.full(sol.x)
        return float(np.sqrt(np.mean(sol.fun ** 2)))


def fit_candidate(win, P0, candidate, recal, start, effect_nfev=None, joint_nfev=None, S=None):
    """Fit recalibration + effect parameters of ``candidate`` on windows ``win``.

    ``start`` holds starting values of the recalibration parameters (the
    recalibrated nominal fit).  The effect's parameters are fitted first with
    the recalibration held (from the best grid start), then all jointly for a
    few iterations (``*_nfev`` bound the residual evaluations of each stage;
    each Jacobian costs one batch more), for each of the candidate's command
    delays.  Returns the best :class:`Fit`.
    """
    free = tuple(recal) + tuple(candidate.free)
    n_recal = len(recal)
    effect_nfev = candidate.effect_nfev if effect_nfev is None else effect_nfev
    joint_nfev = candidate.joint_nfev if joint_nfev is None else joint_nfev
    best = None
    for delay in candidate.delays:
        starts = [list(start) + list(g) for g in candidate.grid] or \
            [list(start) + [f.start for f in candidate.free]]
        Z0 = [np.array([f.to_z(min(max(v, f.lo), f.hi)) for f, v in zip(free, s)]) for s in starts]
        obj = Objective(win, P0, candidate, free, delay, Z0[0], np.arange(len(free)), S)
        if len(Z0) > 1:
            obj.z_all = Z0[int(np.argmin(np.sqrt(np.mean(obj.batch(Z0) ** 2, axis=1))))]
        if candidate.free:
            obj.active = np.arange(n_recal, len(free))
            obj.solve(effect_nfev)
        obj.active = np.arange(len(free))
        train = obj.solve(joint_nfev)
        if best is None or train < best.train_gap:
            best = Fit(candidate, [f.name for f in free], obj.values(obj.z_all[obj.active]),
                       delay, train, obj.nfev)
    return best


def evaluate(win, P0, fit, S=None):
    """Scaled residuals (K, W', 3) and gap of a fitted candidate on windows ``win``
    (start-state directions S projected out when given)."""
    P = fit.P(P0)
    r = project(residuals(win, predict(win, P[None, :], [fit.delay], fit.candidate.n_sub)), S)[0]
    return r, float(gap(r[None])[0])
