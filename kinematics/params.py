"""The parameter registry: every model parameter by name, with a flat vector view for the solver.

Each parameter belongs to one named effect at one location and knows its unit, nominal value, bounds and
active flag. Values are held in SI (m, rad, kg, 1/K, m/N, rad/(N·m), …); ``unit`` and ``scale`` give the
display unit used in files and on screens (``value_display = value_si · scale``).

Priors (MAP / Tikhonov), what the solver adds to the measurements as extra residual rows:

- per parameter, a Gaussian prior ``N(prior_mean, prior_sigma²)`` [SI] (``prior_sigma = inf``: none, the
  default; ``prior_mean`` defaults to the nominal value): row ``(x_i − μ_i) / σ_i``;
- quadratic penalties (:class:`Penalty`): rows ``√weight · (L · x[indices] − target)``, a Gaussian prior on the
  combinations ``L·x`` with σ = 1/√weight — e.g. second differences of an error map's knots (smoothness),
  or a decaying prior on a harmonic spectrum.

Both rows are dimensionless (in units of their own σ); the solver multiplies them by a reference σ of a reading
so that they weigh against the measurements as a prior does in a posterior. See :mod:`kinematics.solver`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ParamsFileError
from .transforms import Array


@dataclass(frozen=True)
class Parameter:
    """One scalar parameter of the model."""

    name: str
    """Unique name ``effect.location.component`` (``link_geometry.q2.x``)."""
    effect: str
    location: str
    component: str
    unit: str
    """Display unit (``mm``, ``deg``, ``kg``, ``ppm/K``, ``deg/(kN·m)`` …)."""
    scale: float
    """Display units per SI unit."""
    nominal: float
    """Nominal value [SI]."""
    lower: float = -np.inf
    """Lower bound [SI]."""
    upper: float = np.inf
    """Upper bound [SI]."""
    prior_sigma: float = np.inf
    """σ of a Gaussian prior around the nominal value [SI]; inf: no prior (an effect may declare one)."""


@dataclass
class Penalty:
    """A quadratic penalty ``weight · |L · x[indices] − target|²`` over some parameters (a Gaussian prior on L·x).

    ``weight`` is 1/σ² of each row of ``L·x`` [1/SI²] (with L in SI); a penalty with the name of an existing one
    replaces it.
    """

    name: str
    """Unique name, e.g. ``smooth.joint_error_map.q2``."""
    indices: np.ndarray
    """(n,) registry indices of the parameters it involves."""
    L: Array
    """(m, n) matrix of the penalised combinations, e.g. second differences."""
    weight: float
    """λ = 1/σ² of each combination [1/SI²]; 0 switches it off."""
    target: Array = field(default_factory=lambda: np.zeros(0))
    """(m,) value the combinations are pulled towards (default zeros)."""

    def __post_init__(self) -> None:
        self.indices = np.asarray(self.indices, dtype=int).reshape(-1)
        self.L = np.atleast_2d(np.asarray(self.L, dtype=float))
        if self.L.shape[1] != len(self.indices):
            raise ValueError(f"penalty {self.name!r}: L has {self.L.shape[1]} columns for {len(self.indices)} parameters")
        self.target = np.zeros(self.L.shape[0]) if self.target.size == 0 else np.asarray(self.target, dtype=float)
        if self.target.shape != (self.L.shape[0],):
            raise ValueError(f"penalty {self.name!r}: target must have shape ({self.L.shape[0]},)")
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"penalty {self.name!r}: weight must be finite and ≥ 0, got {self.weight}")


def second_difference(n: int) -> Array:
    """(n−2, n) second-difference matrix: row k is x[k] − 2 x[k+1] + x[k+2] (a smoothness penalty on a table)."""
    D = np.zeros((max(n - 2, 0), n))
    for k in range(n - 2):
        D[k, k:k + 3] = (1.0, -2.0, 1.0)
    return D


class Registry:
    """An ordered set of parameters with their current values [SI] and active flags."""

    def __init__(self, params: list[Parameter]):
        names = [p.name for p in params]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"duplicate parameter names: {dup}")
        self.params: tuple[Parameter, ...] = tuple(params)
        self._index = {p.name: i for i, p in enumerate(params)}
        self._selected: dict[tuple[str | None, str | None], np.ndarray] = {}
        self.values: Array = np.array([p.nominal for p in params], dtype=float)
        self.active: np.ndarray = np.ones(len(params), dtype=bool)
        self.sigma: Array = np.full(len(params), np.nan)
        self.prior_sigma: Array = np.array([p.prior_sigma for p in params], dtype=float)
        """σ of each parameter's Gaussian prior [SI]; inf: none."""
        self.prior_mean: Array = np.array([p.nominal for p in params], dtype=float)
        """Mean of each parameter's prior [SI] (default: nominal)."""
        self.penalties: list[Penalty] = []
        self.covariance: tuple[tuple[str, ...], Array] | None = None
        """The posterior covariance [SI²] of the parameters the solver last fitted: their names and the matrix
        (priors included); None before a fit. What a prediction's σ is propagated from."""

    def __len__(self) -> int:
        return len(self.params)

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"no parameter {name!r}; e.g. {', '.join(list(self._index)[:5])} …") from None

    def __contains__(self, name: str) -> bool:
        return name in self._index

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    def select(self, effect: str | None = None, location: str | None = None) -> np.ndarray:
        """Indices of the parameters of one effect and/or location (a fresh array: the caller may edit it)."""
        key = (effect, location)
        got = self._selected.get(key)
        if got is None:  # the diagnosis asks thousands of times: scan the parameters once per question
            got = np.array([i for i, p in enumerate(self.params)
                            if (effect is None or p.effect == effect)
                            and (location is None or p.location == location)], dtype=int)
            self._selected[key] = got
        return got.copy()

    @property
    def active_indices(self) -> np.ndarray:
        return np.flatnonzero(self.active)

    def get_active(self) -> Array:
        """Flat vector of the active parameter values [SI]."""
        return self.values[self.active].copy()

    def set_active(self, x: Array) -> None:
        """Write the flat vector of active values [SI] back."""
        x = np.asarray(x, dtype=float)
        if x.shape != (int(self.active.sum()),):
            raise ValueError(f"expected {int(self.active.sum())} active values, got shape {x.shape}")
        self.values[self.active] = x

    # ------------------------------------------------------------------ priors
    def set_prior(self, name: str, sigma: float, mean: float | None = None) -> None:
        """A Gaussian prior on one parameter: σ [SI] (inf removes it), mean [SI] (default: nominal)."""
        i = self.index(name)
        if not (sigma > 0):
            raise ValueError(f"prior σ of {name!r} must be > 0 (inf: none), got {sigma}")
        self.prior_sigma[i] = sigma
        self.prior_mean[i] = self.params[i].nominal if mean is None else float(mean)

    def add_penalty(self, penalty: Penalty) -> None:
        """Add a quadratic penalty (one with the same name is replaced)."""
        if len(penalty.indices) and (penalty.indices.min() < 0 or penalty.indices.max() >= len(self)):
            raise ValueError(f"penalty {penalty.name!r}: parameter index out of range")
        self.penalties = [p for p in self.penalties if p.name != penalty.name] + [penalty]

    @property
    def has_prior(self) -> bool:
        """True when any prior or penalty touches an active parameter."""
        act = self.active
        return bool(np.isfinite(self.prior_sigma[act]).any()) or any(
            p.weight > 0 and act[p.indices].any() for p in self.penalties)

    def prior_rows(self, values: Array | None = None) -> tuple[Array, Array]:
        """The prior and penalty rows at ``values`` (default: current): (residual (m,), Jacobian (m, P_active)).

        Dimensionless (each row in units of its own σ); rows that touch no active parameter are left out.
        """
        v = self.values if values is None else values
        act = self.active
        n_act = int(act.sum())
        pi = np.flatnonzero(np.isfinite(self.prior_sigma) & act)
        if not len(pi) and not self.penalties:
            return np.zeros(0), np.zeros((0, n_act))
        col = np.full(len(self), -1)
        col[act] = np.arange(n_act)
        rows: list[Array] = []
        jac: list[Array] = []
        if len(pi):
            rows.append((v[pi] - self.prior_mean[pi]) / self.prior_sigma[pi])
            G = np.zeros((len(pi), n_act))
            G[np.arange(len(pi)), col[pi]] = 1.0 / self.prior_sigma[pi]
            jac.append(G)
        for pen in self.penalties:
            a = act[pen.indices]
            if pen.weight <= 0 or not a.any():
                continue
            sw = np.sqrt(pen.weight)
            rows.append(sw * (pen.L @ v[pen.indices] - pen.target))
            G = np.zeros((pen.L.shape[0], n_act))
            G[:, col[pen.indices[a]]] = sw * pen.L[:, a]
            jac.append(G)
        if not rows:
            return np.zeros(0), np.zeros((0, n_act))
        return np.concatenate(rows), np.vstack(jac)

    def copy(self) -> Registry:
        out = Registry(list(self.params))
        out.take(self)
        return out

    def take(self, other: Registry) -> None:
        """Copy values, active flags, σ, priors and penalties from ``other`` for every parameter both have.

        Penalties come over only when every parameter they involve is here.
        """
        if other.params == self.params:
            self.values, self.active, self.sigma = other.values.copy(), other.active.copy(), other.sigma.copy()
            self.prior_sigma, self.prior_mean = other.prior_sigma.copy(), other.prior_mean.copy()
            self.penalties = [Penalty(p.name, p.indices.copy(), p.L.copy(), p.weight, p.target.copy())
                              for p in other.penalties]
            self.covariance = other.covariance  # the same parameters: the same posterior (never edited in place)
            return
        for i, p in enumerate(self.params):
            k = other._index.get(p.name)
            if k is not None:
                self.values[i], self.active[i], self.sigma[i] = other.values[k], other.active[k], other.sigma[k]
                self.prior_sigma[i], self.prior_mean[i] = other.prior_sigma[k], other.prior_mean[k]
        for pen in other.penalties:
            names = [other.params[k].name for k in pen.indices]
            if all(n in self._index for n in names):
                self.add_penalty(Penalty(pen.name, np.array([self._index[n] for n in names]), pen.L.copy(),
                                         pen.weight, pen.target.copy()))

    def to_records(self) -> list[dict]:
        """One JSON-ready record per parameter, values in display units."""
        out = []
        for i, p in enumerate(self.params):
            s = self.sigma[i]
            out.append({
                "name": p.name, "effect": p.effect, "location": p.location, "component": p.component,
                "unit": p.unit, "value": float(self.values[i] * p.scale),
                "sigma": None if not np.isfinite(s) else float(s * p.scale),
                "nominal": float(p.nominal * p.scale), "active": bool(self.active[i]),
            })
            if np.isfinite(self.prior_sigma[i]):
                out[-1]["prior_sigma"] = float(self.prior_sigma[i] * p.scale)
                out[-1]["prior_mean"] = float(self.prior_mean[i] * p.scale)
        return out

    def covariance_record(self) -> dict | None:
        """The posterior covariance for PARAMS.json (display units of each parameter, as its record): the names
        and the upper triangle row by row; None without one."""
        if self.covariance is None:
            return None
        names, cov = self.covariance
        s = np.array([self.params[self._index[n]].scale for n in names])
        c = cov * s[:, None] * s[None, :]
        return {"parameters": list(names), "upper": c[np.triu_indices(len(names))].tolist()}

    def load_covariance(self, rec: dict | None, source: str) -> None:
        """Set :attr:`covariance` from :meth:`covariance_record` (display units → SI)."""
        if rec is None:
            return
        try:
            names, upper = [str(n) for n in rec["parameters"]], np.asarray(rec["upper"], dtype=float)
        except (KeyError, TypeError, ValueError) as exc:
            raise ParamsFileError(f"{source}: covariance needs 'parameters' and a numeric 'upper'") from exc
        n = len(names)
        unknown = [x for x in names if x not in self._index]
        if unknown or upper.shape != (n * (n + 1) // 2,) or not np.isfinite(upper).all():
            raise ParamsFileError(f"{source}: covariance does not match the model's parameters"
                                  + (f" ({unknown[0]!r} is not one of them)" if unknown else
                                     f" (needs {n * (n + 1) // 2} finite numbers for {n} parameters)"))
        c = np.zeros((n, n))
        c[np.triu_indices(n)] = upper
        c = c + np.triu(c, 1).T
        s = np.array([self.params[self._index[x]].scale for x in names])
        self.covariance = (tuple(names), c / s[:, None] / s[None, :])

    def penalty_records(self) -> list[dict]:
        """The penalties as JSON-ready records (parameters by name, L and target in SI, weight in 1/SI²)."""
        return [{"name": p.name, "parameters": [self.params[i].name for i in p.indices], "L": p.L.tolist(),
                 "weight": p.weight, "target": p.target.tolist()} for p in self.penalties]

    def load_penalties(self, records: list[dict], source: str) -> None:
        """Add penalties from :meth:`penalty_records`; unknown parameter names are an error."""
        for k, rec in enumerate(records):
            try:
                names = list(rec["parameters"])
                pen = Penalty(str(rec["name"]), np.array([self.index(n) for n in names], dtype=int),
                              np.asarray(rec["L"], dtype=float), float(rec["weight"]),
                              np.asarray(rec.get("target") or [], dtype=float))
            except (KeyError, TypeError, ValueError) as exc:
                raise ParamsFileError(f"{source}: penalty record {k} is not valid ({exc})") from exc
            self.add_penalty(pen)

    def load_records(self, records: list[dict], source: str) -> None:
        """Set values (and σ) from records written by :meth:`to_records`; unknown names are an error."""
        for k, rec in enumerate(records):
            try:
                name = rec["name"]
                value = float(rec["value"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ParamsFileError(f"{source}: parameter record {k} needs 'name' and a numeric 'value'") from exc
            if name not in self._index:
                raise ParamsFileError(f"{source}: parameter {name!r} does not belong to this model")
            i = self._index[name]
            p = self.params[i]
            if rec.get("unit", p.unit) != p.unit:
                raise ParamsFileError(f"{source}: parameter {name!r} is in {rec.get('unit')!r}, expected {p.unit!r}")
            if not np.isfinite(value):
                raise ParamsFileError(f"{source}: parameter {name!r} has a non-finite value")
            self.values[i] = value / p.scale
            sig = rec.get("sigma")
            self.sigma[i] = np.nan if sig is None else float(sig) / p.scale
            ps = rec.get("prior_sigma")
            if ps is not None:
                try:
                    ps, pm = float(ps), float(rec.get("prior_mean", p.nominal * p.scale))
                except (TypeError, ValueError) as exc:
                    raise ParamsFileError(f"{source}: parameter {name!r} has a non-numeric prior") from exc
                if not ps > 0:
                    raise ParamsFileError(f"{source}: parameter {name!r} has prior_sigma {ps}: it must be > 0")
                self.prior_sigma[i], self.prior_mean[i] = ps / p.scale, pm / p.scale
