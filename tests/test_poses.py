"""Pose sets: repeated configurations spread over the collection (ISO 9283 repeatability)."""

from __future__ import annotations

import numpy as np
import pytest

from app.cli import main
from kinematics.poses import PoseSet, add_repeats, pose_ids


def _set(n: int, dof: int = 7, seed: int = 0) -> PoseSet:
    rng = np.random.default_rng(seed)
    return PoseSet(rng.uniform(-1, 1, (n, dof)), np.ones((n, 3), bool), 0.0)


def test_repeats_are_spread_and_named(kr360):
    ps = add_repeats(kr360, _set(60), configs=3, visits=3)
    assert len(ps.q) == 66
    rep = ps.repeat_of
    assert rep is not None and int(np.sum(rep >= 0)) == 6
    assert int(np.sum(rep < 0)) == 60
    for k in np.flatnonzero(rep >= 0):  # a revisit is the very configuration of the pose it repeats
        assert rep[rep[k]] == -1
        np.testing.assert_array_equal(ps.q[k], ps.q[rep[k]])
    ids = pose_ids(ps)
    assert len(set(ids)) == len(ids)
    revisits = [i for i in ids if "r" in i]
    assert len(revisits) == 6 and {i.split("r")[0] for i in revisits}.__len__() == 3
    # each revisit has the joint values of the pose it is named after
    by_id = dict(zip(ids, ps.q, strict=True))
    for i in revisits:
        np.testing.assert_array_equal(by_id[i], by_id[i.split("r")[0]])
    # spread over the collection: revisits are not bunched at one end
    pos = np.flatnonzero(rep >= 0)
    assert pos.min() < 30 < pos.max()


@pytest.mark.parametrize("n", [20, 60, 200])
def test_visits_of_a_configuration_are_spread_never_back_to_back(kr360, n):
    """Review of issue 10: the original visit stayed at its own place while the revisits went to fixed slots, so
    1 configuration in 10 was visited twice in a row (the robot did not move between: that measures the tracker, not
    the repeatability, ISO 9283 approaches from elsewhere). Now the visits of each configuration are ~n/visits apart
    and the first in time carries the plain id."""
    for seed in range(30):
        ps = add_repeats(kr360, _set(n, seed=seed), configs=3, visits=3)
        rep = ps.repeat_of
        assert rep is not None
        ids = pose_ids(ps)
        for o in np.flatnonzero(rep < 0):
            at = np.sort(np.r_[o, np.flatnonzero(rep == o)])
            if len(at) == 1:
                continue
            assert at[0] == o and "r" not in ids[o]  # the first visit is the plain pose
            assert np.diff(at).min() >= n // 3 - 1, (seed, at)


def test_no_repeats_and_bad_counts(kr360):
    ps = _set(10)
    assert add_repeats(kr360, ps, configs=0) is ps
    assert pose_ids(ps) == [str(i) for i in range(1, 11)]
    with pytest.raises(ValueError, match="configurations must be ≥ 0"):
        add_repeats(kr360, ps, configs=-1)


def test_cli_poses_adds_repeats_by_default(tmp_path, capsys):
    out = tmp_path / "p.csv"
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "20", "--seed", "3",
                 "--out", str(out)]) == 0
    assert "+ 6 revisits of 3 configurations" in capsys.readouterr().out
    rows = [r for r in out.read_text().splitlines() if r and not r.startswith("#")][1:]
    assert len(rows) == 26 and sum("r" in r.split(",")[0] for r in rows) == 6
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "20", "--seed", "3", "--repeats", "0",
                 "--out", str(out)]) == 0
    assert len([r for r in out.read_text().splitlines() if r and not r.startswith("#")]) == 21


def test_cli_poses_names_the_configurations_it_repeated(tmp_path, capsys):
    """More --repeats than poses: every pose is repeated, and the line says how many were ('of 1000' before)."""
    out = tmp_path / "p.csv"
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "4", "--seed", "3", "--repeats", "1000",
                 "--out", str(out)]) == 0
    assert "+ 8 revisits of 4 configurations" in capsys.readouterr().out


def _d_optimal_reference(rows, count, ridge=1e-9):
    """The greedy D-optimal choice as it was: K_i = L⁻¹ J_iᵀ by a general solve per candidate."""
    C, r, P = rows.shape
    scale = np.linalg.norm(rows.reshape(-1, P), axis=0)
    scale[scale == 0] = 1.0
    X = rows / scale
    M = ridge * C * np.eye(P)
    chosen, free = [], np.ones(C, dtype=bool)
    for _ in range(count):
        K = np.linalg.solve(np.linalg.cholesky(M)[None], np.swapaxes(X, 1, 2))
        gain = np.linalg.slogdet(np.eye(r)[None] + np.swapaxes(K, 1, 2) @ K)[1]
        gain[~free] = -np.inf
        chosen.append(int(np.argmax(gain)))
        free[chosen[-1]] = False
        M = M + X[chosen[-1]].T @ X[chosen[-1]]
    return np.array(chosen), float(np.linalg.slogdet(M)[1])


def test_d_optimal_by_one_triangular_solve_picks_the_same_poses(kr360):
    """Issue 23: the general solve factored L again for every candidate (87 % of the time at 240 poses); one
    triangular solve of every candidate's rows picks the identical poses."""
    from kinematics.identifiability import analyse
    from kinematics.model import FlexibleModel
    from kinematics.poses import d_optimal, identification_rows, random_pose_set
    from kinematics.spec import parse_spec

    pool = random_pose_set(kr360, np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3]), 150, np.radians(40),
                           np.random.default_rng(3))
    model = FlexibleModel(kr360, parse_spec(kr360, "seed"))
    rows = identification_rows(model, pool.q, pool.visible)
    rows = rows[:, :, analyse(rows.reshape(-1, rows.shape[-1]), model.registry.names).keep]
    rng = np.random.default_rng(0)
    for R, n in ((rows, 40), (rng.normal(size=(200, 9, 30)) * rng.uniform(0.01, 100, 30), 50)):
        idx, logdet = d_optimal(R, n)
        ref, ref_logdet = _d_optimal_reference(R, n)
        np.testing.assert_array_equal(idx, ref)
        assert logdet == pytest.approx(ref_logdet, rel=1e-9)


def test_the_continuous_bound_lies_below_every_design_of_the_pool():
    """i_bound is the least prediction variance any design of the pool can have: below the greedy D- and
    I-optimal designs and the whole pool scaled to the count; greedy I-optimal, which minimises it, is below D."""
    from kinematics.poses import d_optimal, i_bound, i_optimal, prediction_variance

    rng = np.random.default_rng(4)
    rows = rng.normal(size=(120, 6, 12)) * rng.uniform(0.2, 5, 12)
    n = 30
    b, w = i_bound(rows, n, rows)
    assert w.sum() == pytest.approx(n) and (w >= 0).all()
    t_d = prediction_variance(rows[d_optimal(rows, n)[0]], rows)
    t_i = prediction_variance(rows[i_optimal(rows, n, rows)[0]], rows)
    t_all = prediction_variance(rows, rows) * len(rows) / n  # the pool itself, as n poses' worth of information
    assert b <= t_i <= t_d and b <= t_all
    # the bound is tight for the relaxation: the weights' own variance equals it
    M = np.einsum("c,cri,crj->ij", w, rows, rows)
    H = rows.reshape(-1, 12)
    assert np.trace(np.linalg.solve(M, H.T @ H / len(H))) == pytest.approx(b, rel=1e-6)
