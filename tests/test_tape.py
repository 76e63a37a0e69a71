"""The tape evaluators: the numba kernel equals the numpy reference, and both Jacobians equal finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics import tape as tp
from kinematics.transforms import rot_axis


def random_tape(rng: np.random.Generator, n: int = 7, n_params: int = 12, dof: int = 4) -> tp.Tape:
    """A chain of random placements, joint motions (base = q) and parameter-carrying factors."""
    b = tp.TapeBuilder(n)
    q = rng.uniform(-2, 2, (n, dof))
    joint_op, is_rot = [], []

    def terms() -> list[tuple[int, np.ndarray | float]]:
        return [(int(rng.integers(n_params)), rng.normal(size=n) if rng.random() < 0.5 else float(rng.normal()))
                for _ in range(int(rng.integers(0, 3)))]

    for j in range(dof):
        ax = rng.normal(size=3)
        b.const(rot_axis(ax / np.linalg.norm(ax), rng.normal()), rng.normal(size=3) * 0.3)
        for _ in range(2):
            axis = np.eye(3)[rng.integers(3)] if rng.random() < 0.5 else rng.normal(size=3)
            axis = axis / np.linalg.norm(axis)
            (b.rot if rng.random() < 0.5 else b.trans)(axis, 0.0, terms())
        rot = bool(rng.random() < 0.75)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        joint_op.append((b.rot if rot else b.trans)(axis, q[:, j], terms()))
        is_rot.append(rot)
    local = rng.normal(size=(3, 3)) * 0.2
    local_terms = [(int(rng.integers(n_params)), int(rng.integers(2)), int(rng.integers(3))) for _ in range(3)]
    return b.finish(local, local_terms, rot_axis(np.array([0.0, 0.0, 1.0]), 0.3), joint_op, is_rot,
                    ["A", "B", "TCP"])


def test_simple_chain_by_hand():
    """Rot z by θ + x0 then translate along x by L: the point is L (cos, sin, 0); J by hand."""
    th = np.array([0.0, 0.4, 1.2])
    b = tp.TapeBuilder(3)
    b.rot(np.array([0.0, 0.0, 1.0]), th, [(0, 1.0)])
    b.trans(np.array([1.0, 0.0, 0.0]), 0.0, [(1, 1.0)])
    t = b.finish(np.zeros((1, 3)), [], np.eye(3), [0], [True], ["TCP"])
    x = np.array([0.1, 2.0])
    for ev in (tp.evaluate_numpy, tp.evaluate):
        out = ev(t, x, jacobian=True, joint_jacobian=True)
        a = th + 0.1
        np.testing.assert_allclose(out.points[:, 0], np.stack([2 * np.cos(a), 2 * np.sin(a), 0 * a], -1), atol=1e-14)
        np.testing.assert_allclose(out.J[:, 0, :, 0], np.stack([-2 * np.sin(a), 2 * np.cos(a), 0 * a], -1),
                                   atol=1e-14)
        np.testing.assert_allclose(out.J[:, 0, :, 1], np.stack([np.cos(a), np.sin(a), 0 * a], -1), atol=1e-14)
        np.testing.assert_allclose(out.Jq[:, :3, 0], out.J[:, 0, :, 0], atol=1e-14)
        np.testing.assert_allclose(out.J_rot[:, 2, 0], 1.0)


@pytest.mark.parametrize("seed", range(6))
def test_numba_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    t = random_tape(rng)
    t.validate(12)
    x = rng.normal(size=12) * 0.1
    active = rng.random(12) < 0.7
    a = tp.evaluate_numpy(t, x, active, jacobian=True, joint_jacobian=True)
    if not tp.numba_enabled():
        pytest.skip("numba not available")
    b = tp.evaluate_numba(t, x, active, jacobian=True, joint_jacobian=True)
    for u, v in zip(a, b, strict=True):
        np.testing.assert_allclose(u, v, rtol=0, atol=1e-13)
    c = tp.evaluate_numba(t, x, active)
    assert c.J is None and c.Jq is None
    np.testing.assert_allclose(c.points, a.points, atol=1e-13)


def _vee_skew(W: np.ndarray) -> np.ndarray:
    return np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]], -1) / 2


@pytest.mark.parametrize("ev", [tp.evaluate_numpy, tp.evaluate])
@pytest.mark.parametrize("seed", range(3))
def test_jacobians_equal_finite_differences(ev, seed):
    rng = np.random.default_rng(100 + seed)
    t = random_tape(rng)
    x = rng.normal(size=12) * 0.1
    out = ev(t, x, jacobian=True, joint_jacobian=True)
    h = 1e-6
    for c in range(12):
        d = np.zeros(12)
        d[c] = h
        up, dn = ev(t, x + d), ev(t, x - d)
        np.testing.assert_allclose(out.J[..., c], (up.points - dn.points) / (2 * h), atol=1e-8)
        dR = (up.R_tcp - dn.R_tcp) / (2 * h) @ np.swapaxes(out.R_tcp, -1, -2)
        np.testing.assert_allclose(out.J_rot[..., c], _vee_skew(dR), atol=1e-8)
    for j, k in enumerate(t.joint_op):
        base = t.base.copy()
        base[k] += h
        up = tp.Tape(**{**t.__dict__, "base": base})
        base = t.base.copy()
        base[k] -= h
        dn = tp.Tape(**{**t.__dict__, "base": base})
        pu, pd = ev(up, x), ev(dn, x)
        np.testing.assert_allclose(out.Jq[:, :3, j], (pu.points[:, -1] - pd.points[:, -1]) / (2 * h), atol=1e-8)
        dR = (pu.R_tcp - pd.R_tcp) / (2 * h) @ np.swapaxes(out.R_tcp, -1, -2)
        np.testing.assert_allclose(out.Jq[:, 3:, j], _vee_skew(dR), atol=1e-8)


def test_validate_names_the_problem():
    t = random_tape(np.random.default_rng(0))
    with pytest.raises(ValueError, match="param index out of range"):
        t.validate(3)
