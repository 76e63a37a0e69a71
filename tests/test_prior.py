"""Priors (MAP / Tikhonov) in the solver: pinned unobservable parameters, weak priors, smoothness penalties,
the augmented residual against finite differences, identifiability and σ from the posterior, PARAMS.json."""

import numpy as np
import pytest

from kinematics.model import FlexibleModel
from kinematics.params import Penalty, second_difference
from kinematics.params_io import load_params, save_params
from kinematics.poses import random_pose_set
from kinematics.registration import register
from kinematics.simulate import SimOptions, simulate
from kinematics.solver import SolveOptions, solve

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])
SIGMA = 15e-6


@pytest.fixture(scope="module")
def rigid_data(kr360_rigid_cell):
    return kr360_rigid_cell[1]


def test_prior_pins_unobservable_and_dependent_parameters(kr360, rigid_data):
    # payload mass moves nothing without a compliance (a zero column); the rail's x shift is the tracker's x shift
    model = FlexibleModel(kr360, "rigid+payload")
    register(model, rigid_data)
    reg = model.registry
    m_nom = reg.params[reg.index("payload.-.mass")].nominal
    reg.set_prior("payload.-.mass", 5.0, m_nom + 2.0)
    reg.set_prior("rail_geometry.e1.x", 1e-4, 5e-5)
    res = solve(model, rigid_data)
    assert "payload.-.mass" not in res.fixed and "rail_geometry.e1.x" not in res.fixed
    assert res.identifiability is not None and "payload.-.mass" not in res.identifiability.unobservable
    assert "payload.-.x" in res.fixed  # no prior: still named and fixed
    i_m, i_x = reg.index("payload.-.mass"), reg.index("rail_geometry.e1.x")
    assert reg.values[i_m] == pytest.approx(m_nom + 2.0, abs=1e-9)
    assert reg.sigma[i_m] == pytest.approx(5.0, rel=1e-6)
    assert reg.values[i_x] == pytest.approx(5e-5, abs=1e-9)
    assert reg.sigma[i_x] == pytest.approx(1e-4, rel=1e-3)  # the data see only tracker x + rail x
    # each pinned parameter adds no effective degree of freedom (trace of the hat matrix)
    assert res.n_effective == pytest.approx(int(reg.active.sum()) - 2, abs=1e-3)
    assert res.rms < 1.2 * np.sqrt(3) * SIGMA


def test_weak_prior_does_not_bias_a_determined_parameter(kr360, rigid_data):
    free = FlexibleModel(kr360, "rigid")
    register(free, rigid_data)
    weak = FlexibleModel(kr360, "rigid")
    weak.registry.take(free.registry)
    solve(free, rigid_data)
    for i, p in enumerate(weak.registry.params):
        if p.effect == "link_geometry" and free.registry.active[i]:  # the parameters the data determine
            weak.registry.set_prior(p.name, 0.01 if p.unit == "mm" else np.radians(5.0))  # 10 mm, 5°
    weak.registry.active[:] = free.registry.active  # (a prior on a parameter would also determine its aliases)
    res = solve(weak, rigid_data)
    rf, rw = free.registry, weak.registry
    act = rf.active_indices
    assert np.array_equal(rf.active, rw.active)
    z = (rw.values[act] - rf.values[act]) / rf.sigma[act]
    assert np.abs(z).max() < 0.05
    assert np.allclose(rw.sigma[act], rf.sigma[act], rtol=0.05)
    assert int(rw.active.sum()) - 0.01 < res.n_effective < int(rw.active.sum())


def test_smoothness_penalty_recovers_a_smooth_map(kr360):
    spec = "rigid+joint_error_map@q3(knots=41)"
    truth = FlexibleModel(kr360, spec)
    tr = truth.registry
    knots = tr.select("joint_error_map", "q3")
    lo, hi = kr360.joints[3].lower, kr360.joints[3].upper
    theta = np.linspace(lo, hi, len(knots))
    tr.values[knots] = np.radians(0.01) * np.sin(2 * np.pi * (theta - lo) / (hi - lo) * 1.5)  # 36 µrad, 1.5 periods
    rng = np.random.default_rng(22)
    ps = random_pose_set(kr360, VOLUME, 150, np.radians(30), rng)
    data = simulate(kr360, ps.q, truth, rng, SimOptions(noise=SIGMA, dropout=0.0)).data
    seen = (theta > data.q[:, 3].min() + 0.1) & (theta < data.q[:, 3].max() - 0.1)
    assert seen.sum() >= 8

    def fit(weight: float) -> tuple[FlexibleModel, np.ndarray]:
        m = FlexibleModel(kr360, spec)
        register(m, data)
        if weight:
            m.registry.add_penalty(Penalty("smooth.q3", knots, second_difference(len(knots)), weight))
        solve(m, data, SolveOptions(sigma_ref=SIGMA))
        return m, m.registry.values[knots]

    # second differences of the truth are ~ a (2π·1.5·h/range)² = 1.1e-6 rad: a prior σ of 2e-6 rad on them
    m_pen, k_pen = fit(1 / 2e-6**2)
    m_free, k_free = fit(0.0)
    # the map's constant part is the joint offset and link geometry: compare shapes (remove the mean over seen knots)

    def shape_error(k: np.ndarray) -> float:
        err = (k - tr.values[knots])[seen]
        return float(np.sqrt(np.mean((err - err.mean()) ** 2)))

    amp = np.radians(0.01)
    assert shape_error(k_pen) < 0.1 * amp  # 0.04 when written
    assert shape_error(k_pen) < shape_error(k_free) / 3  # 0.24 without the penalty
    # the penalty determines every knot but one: a constant map is the joint offset, which no penalty of shape fixes
    assert np.isin(knots, m_pen.registry.active_indices, invert=True).sum() == 1
    assert np.isin(knots, m_free.registry.active_indices, invert=True).sum() >= 10  # without it the unseen ones go


def test_prior_rows_jacobian_matches_finite_differences(kr360):
    model = FlexibleModel(kr360, "rigid+joint_error_map@q2(knots=9)")
    reg = model.registry
    rng = np.random.default_rng(3)
    reg.values[:] += rng.normal(0, 1e-4, len(reg))
    for name in ("link_geometry.q3.x", "joint_offset.q2.offset", "smr_offset.S1.z"):
        reg.set_prior(name, 2e-4, 1e-4)
    knots = reg.select("joint_error_map", "q2")
    reg.add_penalty(Penalty("smooth", knots, second_difference(len(knots)), 1e8, np.full(7, 1e-6)))
    reg.active[knots[:2]] = False  # a penalty over inactive parameters keeps them as constants
    reg.active[reg.index("smr_offset.S1.z")] = False
    r0, G = reg.prior_rows()
    assert G.shape == (2 + 7, int(reg.active.sum()))
    x0 = reg.get_active()
    h = 1e-7
    fd = np.zeros_like(G)
    for k in range(len(x0)):
        reg.set_active(x0 + h * np.eye(len(x0))[k])
        rp = reg.prior_rows()[0]
        reg.set_active(x0 - h * np.eye(len(x0))[k])
        rm = reg.prior_rows()[0]
        fd[:, k] = (rp - rm) / (2 * h)
    reg.set_active(x0)
    assert np.allclose(G, fd, rtol=1e-6, atol=1e-6 * np.abs(G).max())
    # and the rows themselves: (x − μ)/σ for the priors, √λ (L x − t) for the penalty
    i = reg.index("link_geometry.q3.x")
    assert r0[0] == pytest.approx((reg.values[i] - 1e-4) / 2e-4)
    assert np.allclose(r0[2:], np.sqrt(1e8) * (second_difference(9) @ reg.values[knots] - 1e-6))


def test_params_file_carries_priors_and_penalties(kr360, tmp_path):
    model = FlexibleModel(kr360, "rigid+joint_error_map@q2(knots=5)")
    reg = model.registry
    reg.set_prior("smr_offset.S2.y", 2e-5, 1e-5)
    knots = reg.select("joint_error_map", "q2")
    reg.add_penalty(Penalty("smooth.q2", knots, second_difference(5), 4e10))
    save_params(model, tmp_path / "p.json")
    rec = next(r for r in model.registry.to_records() if r["name"] == "smr_offset.S2.y")
    assert rec["prior_sigma"] == pytest.approx(0.02) and rec["prior_mean"] == pytest.approx(0.01)  # mm
    assert "prior_sigma" not in next(r for r in model.registry.to_records() if r["name"] == "smr_offset.S2.x")
    back, _ = load_params(tmp_path / "p.json", kr360)
    b = back.registry
    assert np.array_equal(np.isfinite(b.prior_sigma), np.isfinite(reg.prior_sigma))
    i = b.index("smr_offset.S2.y")
    assert b.prior_sigma[i] == pytest.approx(2e-5) and b.prior_mean[i] == pytest.approx(1e-5)
    assert len(b.penalties) == 1 and b.penalties[0].weight == 4e10
    assert np.array_equal(b.penalties[0].indices, knots) and np.array_equal(b.penalties[0].L, second_difference(5))
    # a model grown from this one keeps them
    grown = back.with_effects("joint_compliance@q2")
    assert grown.registry.prior_sigma[grown.registry.index("smr_offset.S2.y")] == pytest.approx(2e-5)
    assert [p.name for p in grown.registry.penalties] == ["smooth.q2"]
