"""The parameter registry: every model parameter by name, with a flat vector view for the solver.

Each parameter belongs to one named effect at one location and knows its unit, nominal value, bounds and
active flag. Values are held in SI (m, rad, kg, 1/K, m/N, rad/(N·m), …); ``unit`` and ``scale`` give the
display unit used in files and on screens (``value_display = value_si · scale``).
"""

from __future__ import annotations

from dataclasses import dataclass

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


class Registry:
    """An ordered set of parameters with their current values [SI] and active flags."""

    def __init__(self, params: list[Parameter]):
        names = [p.name for p in params]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"duplicate parameter names: {dup}")
        self.params: tuple[Parameter, ...] = tuple(params)
        self._index = {p.name: i for i, p in enumerate(params)}
        self.values: Array = np.array([p.nominal for p in params], dtype=float)
        self.active: np.ndarray = np.ones(len(params), dtype=bool)
        self.sigma: Array = np.full(len(params), np.nan)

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
        """Indices of the parameters of one effect and/or location."""
        return np.array([i for i, p in enumerate(self.params)
                         if (effect is None or p.effect == effect)
                         and (location is None or p.location == location)], dtype=int)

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

    def copy(self) -> Registry:
        out = Registry(list(self.params))
        out.values = self.values.copy()
        out.active = self.active.copy()
        out.sigma = self.sigma.copy()
        return out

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
        return out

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
