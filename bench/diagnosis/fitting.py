"""Output-error least squares of candidate models over replay windows.

Residuals are the scaled differences between measured and replayed x, p1,
p2 (:mod:`replay`), with each window's start-state directions projected out;
Jacobians are forward differences, all perturbed parameter sets replayed in
one parallel batch.  The cost is the mean square residual plus a Gaussian
prior on the recalibration parameters (:mod:`candidates`), weighted as if
each window carried one independent look at the noise floor, so the prior
settles directions the data do not determine and leaves the others to the
data.

Two fits:

- :func:`refine`: Levenberg-Marquardt on all free parameters of a model
  (the recalibration, the chosen model).  Its last Jacobian gives a
  Gauss-Newton covariance, made robust to correlated residuals by a
  sandwich over windows (windows as independent clusters).
- :func:`screen`: an effect's own parameters fitted on top of a refined base
  model, with the base parameters re-solved *linearly* at every step from
  the base model's frozen Jacobian (variable projection).  This is the
  recalibration and the effect fitted jointly, to first order in the
  recalibration, at the cost of the effect's own parameters only: about a
  fifth of the replays of a full joint fit.
"""
from dataclasses import dataclass, field

import numpy as np
from hydroservo import parameters as prm

from .candidates import N_RECAL, Model
from .replay import DZ_FORCE, basis, predict, project_extra, project_q, residuals, state_sensitivities

__all__ = ["Problem", "Fit", "refine", "screen", "evaluate", "cost_at", "bounds"]


@dataclass
class Problem:
    """Windows, their start-state sensitivities, the nominal plant and the prior weight."""

    win: object
    S: object
    P0: np.ndarray
    recal: tuple
    prior_weight: float      # w^2: cost of a one-sigma prior deviation (mean-square units)
    work: dict = None        # {"replays": parameter sets replayed}, shared by the problems of :meth:`at`

    def __post_init__(self):
        self.Q = basis(self.S) if self.S is not None else None
        if self.work is None:
            self.work = {"replays": 0}
        self._base = None             # (P bytes, delay, n_sub, raw residuals) of the replay made by :meth:`at`
        self.last_directions = None   # LuGre: start-deflection directions of the last residuals call
        self.last_direction = None

    @property
    def replays(self):
        return self.work["replays"]

    @replays.setter
    def replays(self, n):
        self.work["replays"] = n

    def at(self, P, delay=0, n_sub=3):
        """The same windows with the start-state directions taken at plant vector P.

        The directions in which an error of each window's estimated x0 and v0 moves
        the outputs depend on the plant (air, lines and a slow valve change them), so
        they are re-taken at the model being fitted or judged, not left at the nominal.
        """
        S, base = state_sensitivities(self.win, P, delay, n_sub, return_base=True)
        self.replays += 3
        prob = Problem(self.win, S, self.P0, self.recal, self.prior_weight, self.work)
        prob._base = (np.asarray(P, dtype=float).tobytes(), int(delay), int(n_sub), base)
        return prob

    def at_fit(self, fit):
        """:meth:`at` the plant vector, delay and sub-steps of a fit."""
        return self.at(fit.P(self.P0), fit.delay, fit.model.n_sub)

    @property
    def N(self):
        return self.win.K * (self.win.W - 5) * 3

    def residuals(self, model, Z, direction=None):
        """Projected residual vectors (len(Z), N) of ``model`` at fit vectors Z.

        LuGre models: ``direction`` (from :attr:`last_direction` at a nearby point)
        is the start-deflection direction projected out, instead of replaying for it
        (finite-difference Jacobians reuse the base point's).
        """
        free = model.free(self.recal)
        Ps = np.stack([model.plant_vector(self.P0, values(free, z)) for z in Z])
        delays = [model.delay] * len(Z)
        if (len(Z) == 1 and self._base is not None
                and self._base[:3] == (Ps[0].tobytes(), model.delay, model.n_sub)):
            r = self._base[3][None].copy()    # the replay :meth:`at` made at this very plant
        else:
            self.replays += len(Z)
            r = residuals(self.win, predict(self.win, Ps, delays, model.n_sub))
        if self.Q is not None:
            r = project_q(r, self.Q)
        if model.presliding:
            # the start bristle deflection is not measured: its direction is projected out too
            if direction is None:
                dz = DZ_FORCE / Ps[:, prm.LUGRE_SIGMA0]
                d = residuals(self.win, predict(self.win, Ps, delays, model.n_sub, dz0=dz))
                if self.Q is not None:
                    d = project_q(d, self.Q)
                d = d - r
                self.replays += len(Z)
            else:
                d = np.broadcast_to(direction, r.shape)
            self.last_directions = d
            self.last_direction = d[-1]
            r = project_extra(r, d)
        return r.reshape(len(Z), -1)

    def prior_terms(self, free, z):
        """(gradient scale vector W (n,), centre z0 (n,)) of the prior (W = 0: flat)."""
        W = np.zeros(len(free))
        z0 = np.zeros(len(free))
        for i, f in enumerate(free):
            z0[i] = f.to_z(f.start)
            if f.prior is not None and i < N_RECAL:
                W[i] = self.prior_weight / f.prior ** 2
        return W, z0


def values(free, z):
    return np.array([f.from_z(zi) for f, zi in zip(free, z)])


def z_of(free, vals):
    return np.array([f.to_z(min(max(v, f.lo), f.hi)) for f, v in zip(free, vals)])


def cost_at(prob, model, z):
    """Training cost (mean square plus prior) of ``model`` at fit vector z."""
    free = model.free(prob.recal)
    W, z0 = prob.prior_terms(free, z)
    r = prob.residuals(model, [z])[0]
    return _cost(prob, r, z, W, z0)


def bounds(free):
    """(lo, hi) arrays of the fit coordinates of ``free``."""
    return _bounds(free)


def _bounds(free):
    lo = np.array([f.z_bounds[0] for f in free])
    hi = np.array([f.z_bounds[1] for f in free])
    return lo, hi


def _steps(free, z):
    return np.array([1e-3 if f.log else 1e-3 * max(abs(zi), 1e-2) for f, zi in zip(free, z)])


@dataclass
class Fit:
    """A fitted model: its fit vector, training cost and (for refined fits) covariance."""

    model: Model
    free: tuple
    z: np.ndarray
    train_gap: float
    r: np.ndarray = None            # training residual vector at z
    J: np.ndarray = None            # Jacobian (N, n) of the residuals (last one computed)
    cov: np.ndarray = None          # covariance of z (sandwich over windows)
    extra: dict = field(default_factory=dict)

    @property
    def values(self):
        return values(self.free, self.z)

    def P(self, P0):
        return self.model.plant_vector(P0, self.values)

    @property
    def delay(self):
        return self.model.delay

    def params(self):
        """{name: value} of every free parameter (physical units); the delay as 'samples'."""
        out = {}
        for f, v in zip(self.free, self.values):
            key = f.name if f.name not in out else f"{f.name}_2"
            out[key] = float(v)
        if self.model.delay:
            out["samples"] = float(self.model.delay)
        return out

    def intervals(self, level=1.96):
        """{name: (lo, hi)} 95 % intervals from the covariance (None without one)."""
        if self.cov is None:
            return None
        out = {}
        sd = np.sqrt(np.maximum(np.diag(self.cov), 0.0))
        for i, f in enumerate(self.free):
            lo_z, hi_z = self.z[i] - level * sd[i], self.z[i] + level * sd[i]
            out[f.name if f.name not in out else f"{f.name}_2"] = (float(f.from_z(lo_z)), float(f.from_z(hi_z)))
        return out


def _cost(prob, r, z, W, z0):
    return float(np.mean(r ** 2) + np.sum(W * (z - z0) ** 2))


def _sandwich(prob, J, r, H):
    """Covariance H^-1 B H^-1 with B the outer products of per-window scores."""
    K = prob.win.K
    N = r.size
    Jk = J.reshape(K, -1, J.shape[1])
    rk = r.reshape(K, -1)
    g = np.einsum("kni,kn->ki", Jk, rk) / N          # per-window score of the mean-square cost
    B = g.T @ g
    Hi = np.linalg.pinv(H)
    return Hi @ B @ Hi


def refine(prob, model, z_start, iterations=5, active=None, tol=1e-4, J0=None):
    """Levenberg-Marquardt fit of a model's free parameters from ``z_start``.

    ``active``: indices of the parameters to fit (default all).  ``J0``: a
    Jacobian (N, m) of the first m parameters from a nearby point (e.g. the
    recalibration's), used for them in the first iteration instead of m more
    replays.  Returns a :class:`Fit` with the last Jacobian and the sandwich
    covariance.
    """
    free = model.free(prob.recal)
    n = len(free)
    act = np.arange(n) if active is None else np.asarray(active)
    lo, hi = _bounds(free)
    W, z0 = prob.prior_terms(free, z_start)
    z = np.clip(np.array(z_start, dtype=float), lo, hi)
    r = prob.residuals(model, [z])[0]
    d_cur = getattr(prob, "last_direction", None) if model.presliding else None
    N = r.size
    cost = _cost(prob, r, z, W, z0)
    mu = 1e-3
    J = None
    for it in range(iterations):
        reuse = J0.shape[1] if (J0 is not None and it == 0) else 0
        cols = [i for i in act if i >= reuse]
        h = _steps([free[i] for i in cols], z[cols])
        Z = []
        for j, i in enumerate(cols):
            zz = z.copy()
            zz[i] += h[j] if zz[i] + h[j] <= hi[i] else -h[j]
            Z.append(zz)
        R = prob.residuals(model, Z, direction=d_cur) if Z else np.zeros((0, N))
        J = np.zeros((N, n))
        if reuse:
            J[:, :reuse] = J0
        for j, i in enumerate(cols):
            J[:, i] = (R[j] - r) / (Z[j][i] - z[i])
        Ja = J[:, act]
        H = Ja.T @ Ja / N + np.diag(W[act])
        g = Ja.T @ r / N + W[act] * (z[act] - z0[act])
        improved = False
        for _ in range(3):
            D = np.diag(np.maximum(np.diag(H), 1e-12))
            step = -np.linalg.solve(H + mu * D, g)
            zt = z.copy()
            zt[act] = np.clip(z[act] + step, lo[act], hi[act])
            rt = prob.residuals(model, [zt])[0]
            ct = _cost(prob, rt, zt, W, z0)
            if ct < cost:
                rel = (cost - ct) / max(cost, 1e-300)
                z, r, cost = zt, rt, ct
                if model.presliding:
                    d_cur = prob.last_direction
                mu = max(mu / 5.0, 1e-6)
                improved = True
                break
            mu *= 8.0
        if (not improved or rel < tol) and not reuse:
            break
    fit = Fit(model, free, z, float(np.sqrt(np.mean(r ** 2))), r, J)
    if J is not None:
        Ja = J[:, act]
        H = Ja.T @ Ja / N + np.diag(W[act])
        cov = np.zeros((n, n))
        cov[np.ix_(act, act)] = _sandwich(prob, Ja, r, H)
        fit.cov = cov
    return fit


def _varpro(base, W, z0, rc, const=True, zb=None):
    """Linear re-solve of the base parameters for residual vectors rc (m, N).

    Returns (projected residuals (m, N), base steps (m, nb), costs (m,)).
    ``const=False``: the linear part only (for projecting Jacobian columns).
    """
    J = base.J
    N = J.shape[0]
    zb = base.z if zb is None else zb
    if "Hinv" not in base.extra:
        base.extra["Hinv"] = np.linalg.inv(J.T @ J / N + np.diag(W))
    rhs = rc @ J / N + ((W * (zb - z0))[None, :] if const else 0.0)
    d = -rhs @ base.extra["Hinv"].T
    rp = rc + d @ J.T
    cost = np.mean(rp ** 2, axis=1) + np.sum(W[None, :] * (zb[None, :] + d - z0[None, :]) ** 2, axis=1)
    return rp, d, cost


def screen(prob, base, cand, delays=None):
    """Fit candidate ``cand`` on top of the refined ``base`` fit (variable projection).

    Returns a :class:`Fit` of the combined model whose base part is the base
    values plus the linear re-solve (clipped to the bounds).  No covariance.
    """
    delays = tuple(delays) if delays is not None else (cand.delays if cand.delays != (0,) else (base.model.delay,))
    nb = len(base.free)
    Wb, z0b = prob.prior_terms(base.free, base.z)
    zb0 = base.z.copy()
    for name in cand.reset:       # parameters that absorb this effect start again from nominal
        i = [f.name for f in base.free].index(name)
        zb0[i] = z0b[i]
    best = None
    for delay in delays:
        model = base.model.with_candidate(cand, delay)
        free = model.free(prob.recal)
        lo, hi = _bounds(free)
        ne = len(cand.free)
        if ne == 0:
            r = prob.residuals(model, [zb0])[0]
            rp, d, cost = _varpro(base, Wb, z0b, r[None], zb=zb0)
            z = np.clip(zb0 + d[0], lo, hi)
            fit = Fit(model, free, z, float(np.sqrt(np.mean(rp[0] ** 2))))
            fit.extra["cost"] = float(cost[0])
        else:
            starts = cand.grid or (tuple(f.start for f in cand.free),)
            TH = [z_of(cand.free, g) for g in starts]
            R = prob.residuals(model, [np.concatenate([zb0, th]) for th in TH])
            rp, d, cost = _varpro(base, Wb, z0b, R, zb=zb0)
            k = int(np.argmin(cost))
            th, r, c, dk, rpb = TH[k], R[k], cost[k], d[k], rp[k]
            d_cur = None
            if model.presliding:   # the start-deflection direction at the best start
                d_cur = np.array(prob.last_directions[k])
            mu = 1e-3
            for _ in range(cand.iterations):
                h = _steps(cand.free, th)
                Z = []
                for j in range(ne):
                    t2 = th.copy()
                    t2[j] += h[j] if t2[j] + h[j] <= hi[nb + j] else -h[j]
                    Z.append(np.concatenate([zb0, t2]))
                Rj = prob.residuals(model, Z, direction=d_cur)
                Jt = np.stack([(Rj[j] - r) / (Z[j][nb + j] - th[j]) for j in range(ne)], axis=1)
                # projected Jacobian: the base parameters follow linearly
                Pj, _, _ = _varpro(base, Wb, z0b, Jt.T, const=False, zb=zb0)   # (ne, N): (I - J H^-1 J^T / N) J_theta
                A = Pj.T
                N = A.shape[0]
                Hh = A.T @ A / N
                g = A.T @ rpb / N
                ok = False
                for _ in range(3):
                    D = np.diag(np.maximum(np.diag(Hh), 1e-12))
                    t_new = np.clip(th - np.linalg.solve(Hh + mu * D, g), lo[nb:], hi[nb:])
                    rt = prob.residuals(model, [np.concatenate([zb0, t_new])])[0]
                    rpt, dt, ct = _varpro(base, Wb, z0b, rt[None], zb=zb0)
                    if ct[0] < c:
                        rel = (c - ct[0]) / max(c, 1e-300)
                        th, r, c, dk, rpb = t_new, rt, ct[0], dt[0], rpt[0]
                        if model.presliding:
                            d_cur = prob.last_direction
                        mu = max(mu / 5.0, 1e-6)
                        ok = True
                        break
                    mu *= 8.0
                if not ok or rel < 1e-4:
                    break
            z = np.clip(np.concatenate([zb0 + dk, th]), lo, hi)
            fit = Fit(model, free, z, float(np.sqrt(np.mean(rpb ** 2))))
            fit.extra["cost"] = float(c)
        if best is None or fit.extra["cost"] < best.extra["cost"]:
            best = fit
    return best


def evaluate(prob, fit, relinearize=True):
    """Projected residuals (K, W', 3) and gap of a fit on the windows of ``prob``.

    ``relinearize``: project the start-state directions taken at the fit itself
    (:meth:`Problem.at_fit`), so every model is judged on its own terms.
    """
    if relinearize:
        prob = prob.at_fit(fit)
    r = prob.residuals(fit.model, [fit.z])[0]
    return r.reshape(prob.win.K, -1, 3), float(np.sqrt(np.mean(r ** 2)))
