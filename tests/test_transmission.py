"""The fine transmission-error table (smoothness prior) and the linearised cross-validation that tunes it."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics.calibrate import calibrate
from kinematics.crossval import cv_rms, cv_rms_weights, pose_folds
from kinematics.effects import BY_NAME
from kinematics.errors import SpecError
from kinematics.model import FlexibleModel
from kinematics.residuals import residuals
from kinematics.simulate import SimOptions, draw_truth, random_poses, simulate
from kinematics.solver import SolveOptions, solve
from kinematics.spec import make_instance, parse_spec

TABLE = "transmission_error@q3(step=5;range=-120:40;smooth=0.002)"


def _cell(kr360, n: int, seed: int, spec: str, magnitude: float = 1.0):
    rng = np.random.default_rng(seed)
    truth = draw_truth(kr360, parse_spec(kr360, spec), rng, magnitude)
    q = random_poses(kr360, n, rng)
    q[:, 3] = np.radians(rng.uniform(-124, 44, n))  # the table's range, evenly
    return truth, simulate(kr360, q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data


def test_table_declares_knots_over_its_range_and_a_smoothness_prior(kr360):
    m = FlexibleModel(kr360, "rigid+" + TABLE)
    idx = m.registry.select("transmission_error", "q3")
    assert len(idx) == 33  # −120 … 40 every 5°
    (pen,) = [p for p in m.registry.penalties if p.name == "smooth.transmission_error.q3"]
    assert pen.L.shape == (31, 33) and pen.weight == pytest.approx(1 / np.radians(0.002) ** 2)
    with pytest.raises(SpecError, match="range must be LO:HI"):
        parse_spec(kr360, "transmission_error@q3(range=5)")
    with pytest.raises(SpecError, match="more than 400"):
        FlexibleModel(kr360, "transmission_error@q3(step=0.1)")
    with pytest.raises(SpecError, match="cannot sit at 'e1'"):
        parse_spec(kr360, "transmission_error@e1")
    assert "transmission_error" not in {e.effect for e in parse_spec(kr360, "full")}


def test_data_candidates_cover_what_the_data_exercise(kr360):
    j = kr360.joints[3]
    vals = np.radians(np.linspace(-100.2, 20.7, 400))
    cands = BY_NAME["transmission_error"].data_candidates(j, vals)
    assert [c["step"] for c in cands] == ["5", "2.5"]  # 1.5° would leave fewer than 6 poses per knot
    assert all(c["range"] == "-101:21" for c in cands)


def test_a_gear_error_table_is_recovered(kr360):
    # a weak smoothness prior: the drawn gear error has components up to ~40 cycles per turn
    weak = TABLE.replace("smooth=0.002", "smooth=0.05")
    truth, data = _cell(kr360, 450, 3, "rigid+" + weak)
    model = FlexibleModel(kr360, "rigid+" + weak)
    calibrate(model, data, None, opts=SolveOptions(sigma_ref=15e-6))
    idx = model.registry.select("transmission_error", "q3")
    true_vals = truth.registry.values[truth.registry.select("transmission_error", "q3")]
    got = model.registry.values[idx]
    # the table's mean and slope are shared with the joint offset and link geometry: compare the rest
    k = np.arange(len(idx))
    detrend = lambda v: v - np.polyval(np.polyfit(k, v, 1), k)  # noqa: E731
    err = np.sqrt(np.mean((detrend(got) - detrend(true_vals)) ** 2))
    assert err < 0.4 * np.sqrt(np.mean(detrend(true_vals) ** 2))  # noise-limited: 216 poses for 33 knots


def test_linearised_cv_equals_refitting_each_fold(kr360):
    _, data = _cell(kr360, 120, 5, "rigid+" + TABLE)
    model = FlexibleModel(kr360, "rigid+" + TABLE)
    opts = SolveOptions(sigma_ref=15e-6, robust=False)
    calibrate(model, data, None, opts=opts)
    folds = pose_folds(data, 4, seed=1)
    lin = cv_rms(model, data, folds, 15e-6)
    sq, n = 0.0, 0
    for f in range(4):
        m = FlexibleModel(kr360, model.effects)
        m.registry.take(model.registry)
        solve(m, data.subset(np.flatnonzero(folds != f)), SolveOptions(sigma_ref=15e-6, robust=False,
                                                                         identifiability=False))
        e = residuals(m, data.subset(np.flatnonzero(folds == f)), jacobian=False).r
        sq, n = sq + float(np.sum(e**2)), n + len(e) // 3
    assert lin == pytest.approx(np.sqrt(sq / n), rel=0.03)
    # the weight of the model itself gives the same figure; a far weaker prior fits noise and CV says so
    name = "smooth.transmission_error.q3"
    w0 = next(p.weight for p in model.registry.penalties if p.name == name)
    same, weak = cv_rms_weights(model, data, folds, 15e-6, [{name: w0}, {name: w0 * 1e-8}])
    assert same == pytest.approx(lin, rel=1e-9)
    assert weak > lin


def test_without_the_table_cv_sees_the_gap(kr360):
    _, data = _cell(kr360, 300, 7, "rigid+" + TABLE, magnitude=3.0)
    rigid = FlexibleModel(kr360, "rigid")
    calibrate(rigid, data, None)
    with_table = rigid.with_effects([make_instance("transmission_error", "q3",
                                                   {"step": "5", "range": "-120:40"})])
    solve(with_table, data, SolveOptions(sigma_ref=15e-6))
    folds = pose_folds(data, 5)
    assert cv_rms(with_table, data, folds, 15e-6) < 0.8 * cv_rms(rigid, data, folds, 15e-6)


def test_effective_parameters_count_dependent_ones_for_nothing():
    from kinematics.crossval import hat_trace

    rng = np.random.default_rng(0)
    J = rng.normal(size=(60, 4))
    J = np.column_stack([J, 3.0 * J[:, 0]])  # five parameters, four directions: one exactly dependent
    D = J.T @ J
    assert hat_trace(D, D) == pytest.approx(4.0, abs=1e-4)
    G = np.zeros((1, 5))
    G[0, 2] = 10.0  # a prior on the third: it counts for less than one
    k = hat_trace(D + G.T @ G, D)
    assert 3.0 < k < 4.0 - 1e-3


def test_sparse_jacobians_are_scipys_csr_and_their_gram_exact():
    # crossval.sparse: a large mostly-zero matrix (a fine table's Jacobian) as CSR, the same matrix as scipy's own
    # conversion; its Gram matrix equals the dense product; a dense one stays dense
    import scipy.sparse

    from kinematics.crossval import gram, sparse
    rng = np.random.default_rng(3)
    M = np.zeros((900, 130))
    M[:, :5] = rng.normal(size=(900, 5))
    for i in range(900):
        M[i, 5 + rng.choice(125, 4, replace=False)] = rng.normal(size=4)
    S = sparse(M)
    assert scipy.sparse.issparse(S) and S.has_canonical_format
    ref = scipy.sparse.csr_matrix(M)
    assert S.nnz == ref.nnz and np.array_equal(S.indptr, ref.indptr) and np.array_equal(S.indices, ref.indices)
    assert np.array_equal(S.data, ref.data)
    assert np.allclose(gram(S), M.T @ M, rtol=1e-12, atol=1e-12)
    D = rng.normal(size=(900, 130))
    assert sparse(D) is D


@pytest.mark.parametrize("numba", ["1", "0"])
def test_fold_grams_of_a_mostly_zero_jacobian_equal_the_dense_products(numba, monkeypatch):
    # crossval.fold_grams, on the compiled kernel and on scipy's path (COCKPIT_NUMBA=0): per fold of the rows,
    # Jf' W Jf, Jf' W rf and rf' W rf equal the dense products; the matrix it returns is J (CSR, canonical)
    import scipy.sparse

    from kinematics.crossval import fold_grams, normal_of
    monkeypatch.setenv("COCKPIT_NUMBA", numba)
    rng = np.random.default_rng(5)
    J = np.zeros((1200, 140))
    J[:, :6] = rng.normal(size=(1200, 6))
    for i in range(1200):
        J[i, 6 + rng.choice(134, 3, replace=False)] = rng.normal(size=3)
    r, w = rng.normal(size=1200), rng.uniform(0.2, 1.0, size=1200)
    fold = rng.integers(0, 4, size=1200)
    grams, S = fold_grams(J, r, fold, 4, w)
    assert scipy.sparse.issparse(S) and S.has_canonical_format and np.array_equal(S.toarray(), J)
    for f, (G, h, rr) in enumerate(grams):
        Jf, rf, wf = J[fold == f], r[fold == f], w[fold == f]
        np.testing.assert_allclose(G, Jf.T @ (Jf * wf[:, None]), rtol=0, atol=1e-12)
        assert np.array_equal(G, G.T)
        np.testing.assert_allclose(h, Jf.T @ (wf * rf), rtol=0, atol=1e-12)
        assert rr == pytest.approx(float(rf @ (wf * rf)), rel=1e-12)
    D, g = normal_of(J, r)
    np.testing.assert_allclose(D, J.T @ J, rtol=0, atol=1e-11)
    np.testing.assert_allclose(g, J.T @ r, rtol=0, atol=1e-11)


def test_step_and_hat_trace_from_one_factor_are_the_two_computed_apart():
    # fit_weights' step and effective parameters from one Cholesky factor: the bits of System.step and hat_trace,
    # also where the factor fails (a zero direction: the fallback of each)
    from kinematics.crossval import _solve, _step_and_hat_trace, hat_trace
    rng = np.random.default_rng(8)
    X = rng.normal(size=(60, 12))
    D = X.T @ X
    G = np.zeros((2, 12))
    G[0, 3], G[1, 7] = 5.0, 2.0
    for A in (D + G.T @ G, D * np.outer(np.arange(1, 13), np.arange(1, 13))):
        g = rng.normal(size=12)
        d, k = _step_and_hat_trace(A, g, D)
        assert np.array_equal(d, -_solve(A, g)) and k == hat_trace(A, D)
    S = D.copy()
    S[0, 1] = S[1, 0] = 3.0 * np.sqrt(S[0, 0] * S[1, 1])  # indefinite: the factor fails, each falls back
    d, k = _step_and_hat_trace(S, g, S)
    assert np.array_equal(d, -_solve(S, g)) and k == hat_trace(S, S)


def test_fold_grams_of_a_large_dense_jacobian_take_blas():
    # not mostly zeros: the kernel declines after counting, BLAS forms the same per-fold products
    from kinematics.crossval import fold_grams
    rng = np.random.default_rng(6)
    J, r, fold = rng.normal(size=(1200, 140)), rng.normal(size=1200), rng.integers(0, 3, size=1200)
    grams, S = fold_grams(J, r, fold, 3)
    assert S is J
    for f, (G, h, rr) in enumerate(grams):
        Jf, rf = J[fold == f], r[fold == f]
        np.testing.assert_allclose(G, Jf.T @ Jf, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(h, Jf.T @ rf, rtol=1e-12, atol=1e-10)
        assert rr == pytest.approx(float(rf @ rf), rel=1e-12)
