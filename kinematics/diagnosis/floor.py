"""Step 1, the gap: the noise floor from the data (the targets' mutual distances) or the given σ, and the
figures compared with it — RMS and RSS of residuals, gross errors left out, and the χ² tail in log10."""

from __future__ import annotations

import numpy as np
import scipy.special
import scipy.stats

from ..measurements import Dataset
from ..model import FlexibleModel
from ..residuals import residuals
from ..transforms import Array
from ..validation import gross_errors, rss_of
from .options import DiagnoseOptions, NoNoiseFloor


def log10_chi2_sf(x: float, k: int) -> float:
    """log10 of the χ² survival function, finite far into the tail (where the p-value underflows)."""
    v = float(scipy.stats.chi2.logsf(x, k))
    if not np.isfinite(v):
        # tail asymptote of the regularised upper gamma function
        a, z = k / 2.0, x / 2.0
        v = -z + (a - 1) * np.log(z) - float(scipy.special.gammaln(a))
    return v / np.log(10)


def noise_floor(data: Dataset) -> tuple[float | None, int]:
    """σ per axis [m] from the scatter of the targets' mutual distances, and the number of pairs used.

    Pairs whose distance never varies (targets derived from others, like the 6-D files' TX/TY) are skipped."""
    by_pose: dict[int, dict[int, Array]] = {}
    for k in range(data.n_obs):
        by_pose.setdefault(int(data.obs_pose[k]), {})[int(data.obs_target[k])] = data.xyz[k]
    pairs: dict[tuple[int, int], list[float]] = {}
    for obs in by_pose.values():
        ts = sorted(obs)
        for i, a in enumerate(ts):
            for b in ts[i + 1:]:
                pairs.setdefault((a, b), []).append(float(np.linalg.norm(obs[a] - obs[b])))
    num, den, used = 0.0, 0, 0
    for d in pairs.values():
        if len(d) < 5:
            continue
        d_arr = np.asarray(d)
        # a robust spread (MAD): a mis-seated SMR must not inflate the floor
        mad = 1.4826 * np.median(np.abs(d_arr - np.median(d_arr)))
        if mad < 1e-7:
            continue
        keep = np.abs(d_arr - np.median(d_arr)) < 5 * mad
        num += float(np.var(d_arr[keep], ddof=1)) * (int(keep.sum()) - 1)
        den += int(keep.sum()) - 1
        used += 1
    if den < 10:
        return None, used
    return float(np.sqrt(num / den / 2.0)), used


def noise_sigma(train: Dataset, opts: DiagnoseOptions) -> tuple[float, str]:
    """σ per axis [m] of a reading and where it comes from."""
    sigma, n_pairs = noise_floor(train)
    source = f"target distances ({n_pairs} pairs)"
    if opts.noise_mm is not None:
        sigma, source = opts.noise_mm / 1000.0, "given noise sigma"
    if sigma is None:
        raise NoNoiseFloor("the noise floor cannot be estimated from these data (fewer than two independently "
                           "measured targets per pose): give the noise sigma (σ per axis of a reading, mm)")
    return sigma, source


def rms_at(model: FlexibleModel, data: Dataset) -> float:
    e = np.linalg.norm(residuals(model, data, jacobian=False).r.reshape(-1, 3), axis=1)
    e = e[~gross_errors(e)]
    return float(np.sqrt(np.mean(e**2)))


def rss_at(model: FlexibleModel, data: Dataset) -> float:
    return rss_of(residuals(model, data, jacobian=False).r)
