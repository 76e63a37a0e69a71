"""The penalised harmonic spectrum of one joint (many orders as one effect, a ridge prior on every coefficient)."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics.calibrate import calibrate
from kinematics.crossval import cv_rms_weights, pose_folds
from kinematics.errors import SpecError
from kinematics.model import FlexibleModel
from kinematics.residuals import residuals
from kinematics.simulate import SimOptions, draw_truth, random_poses, simulate
from kinematics.solver import SolveOptions
from kinematics.spec import parse_spec

SPECTRUM = "harmonic_spectrum@q3(orders=2-20;sigma={})"
NOISE = 15e-6


def _cell(kr360, n: int, seed: int, spec: str, magnitude: float = 1.0):
    rng = np.random.default_rng(seed)
    truth = draw_truth(kr360, parse_spec(kr360, spec), rng, magnitude)
    q = random_poses(kr360, n, rng)
    return truth, simulate(kr360, q, truth, rng, SimOptions(noise=NOISE, dropout=0.0)).data


def test_spectrum_declares_every_order_and_a_ridge_prior(kr360):
    m = FlexibleModel(kr360, "rigid+" + SPECTRUM.format("0.002"))
    idx = m.registry.select("harmonic_spectrum", "q3")
    assert [m.registry.params[i].component for i in idx[:4]] == ["sin2", "cos2", "sin3", "cos3"]
    assert len(idx) == 38 and all(m.registry.params[i].unit == "deg" for i in idx)
    (pen,) = [p for p in m.registry.penalties if p.name == "ridge.harmonic_spectrum.q3"]
    assert np.array_equal(pen.L, np.eye(38)) and pen.weight == pytest.approx(1 / np.radians(0.002) ** 2)
    assert not [p for p in FlexibleModel(kr360, "rigid+" + SPECTRUM.format("0")).registry.penalties
                if p.name.startswith("ridge.")]
    with pytest.raises(SpecError, match="harmonic orders start at 2"):
        parse_spec(kr360, "harmonic_spectrum@q3(orders=1-5)")
    with pytest.raises(SpecError, match="harmonic orders end at 200"):
        parse_spec(kr360, "harmonic_spectrum@q3(orders=2-300)")
    with pytest.raises(SpecError, match="sigma must be a decimal number"):
        parse_spec(kr360, "harmonic_spectrum@q3(sigma=big)")
    with pytest.raises(SpecError, match="cannot sit at 'e1'"):
        parse_spec(kr360, "harmonic_spectrum@e1")
    assert "harmonic_spectrum" not in {e.effect for e in parse_spec(kr360, "full")}


def _error(values: np.ndarray, orders: range, th: np.ndarray) -> np.ndarray:
    """The joint's error Σ a_k sin kθ + b_k cos kθ at ``th``, less its mean (the joint offset holds that)."""
    e = sum(values[2 * n] * np.sin(k * th) + values[2 * n + 1] * np.cos(k * th) for n, k in enumerate(orders))
    return e - np.mean(e)


def test_a_simulated_spectrum_is_recovered(kr360):
    truth, data = _cell(kr360, 250, 11, "rigid+" + SPECTRUM.format("0.002"), magnitude=3.0)
    true_vals = truth.registry.values[truth.registry.select("harmonic_spectrum", "q3")]
    model = FlexibleModel(kr360, "rigid+" + SPECTRUM.format("0.01"))
    calibrate(model, data, None, opts=SolveOptions(sigma_ref=NOISE))
    got = model.registry.values[model.registry.select("harmonic_spectrum", "q3")]
    # q3 turns over 270° of its 360°: single coefficients are not identifiable on their own (without the prior
    # their σ is ~0.5°), the joint's error over the angles the poses cover is
    th = np.linspace(data.q[:, 3].min(), data.q[:, 3].max(), 500)
    want, have = _error(true_vals, range(2, 21), th), _error(got, range(2, 21), th)
    assert np.sqrt(np.mean(want**2)) > np.radians(0.004)
    assert np.sqrt(np.mean((have - want) ** 2)) < 0.1 * np.sqrt(np.mean(want**2))
    # and the rigid model alone leaves what the spectrum explains
    rigid = FlexibleModel(kr360, "rigid")
    calibrate(rigid, data, None)
    assert _rms(rigid, data) > 1.5 * _rms(model, data)


def _rms(model: FlexibleModel, data) -> float:
    return float(np.sqrt(np.mean(residuals(model, data, jacobian=False).r.reshape(-1, 3) ** 2) * 3))


def test_cross_validation_weighs_the_prior_by_what_the_data_hold(kr360):
    # on a spectrum, a prior that pins the coefficients to zero cross-validates worse than a loose one;
    # on effect-free data the tight prior is as good as any (nothing to fit but noise)
    name = "ridge.harmonic_spectrum.q3"
    weights = [{name: 1 / np.radians(s) ** 2} for s in (0.00005, 0.01)]
    for spec, loose_wins in (("rigid+" + SPECTRUM.format("0.002"), True), ("rigid", False)):
        _, data = _cell(kr360, 240, 5, spec, magnitude=3.0)
        model = FlexibleModel(kr360, "rigid+" + SPECTRUM.format("0.01"))
        calibrate(model, data, None, opts=SolveOptions(sigma_ref=NOISE))
        tight, loose = cv_rms_weights(model, data, pose_folds(data, 5, seed=2), NOISE, weights)
        if loose_wins:
            assert loose < 0.7 * tight
        else:
            assert tight <= loose * 1.02
