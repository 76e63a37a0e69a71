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


@pytest.mark.parametrize("seed", range(4))
def test_rows_at_the_observations_equal_the_full_jacobian_there(seed):
    """evaluate_rows (what the solver iterates on) = evaluate(...).J at the observed points, rows in the order
    of the observations (unsorted, repeated and missing targets, the TCP unobserved), numba and numpy."""
    rng = np.random.default_rng(seed)
    t = random_tape(rng, n=9)
    x = rng.normal(size=12) * 0.1
    active = rng.random(12) < 0.7
    obs_pose = rng.integers(0, 9, size=20)
    obs_target = rng.integers(0, 2, size=20)
    full = tp.evaluate_numpy(t, x, active, jacobian=True)
    want = full.J[obs_pose, obs_target].reshape(60, -1)
    got = tp.evaluate_rows(t, x, active, obs_pose, obs_target)
    np.testing.assert_allclose(got.J, want, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got.points, full.points, rtol=0, atol=1e-13)
    assert got.J.shape == (60, int(active.sum()))


@pytest.mark.parametrize("numba", ["1", "0"])
def test_rows_on_both_paths_for_no_and_some_observations(numba, monkeypatch):
    """evaluate_rows on the compiled path and on the numpy one (COCKPIT_NUMBA=0): the same rows, (3 K, A) also
    for K = 0 observations."""
    monkeypatch.setenv("COCKPIT_NUMBA", numba)
    rng = np.random.default_rng(7)
    t = random_tape(rng, n=5)
    x = rng.normal(size=12) * 0.1
    active = rng.random(12) < 0.7
    full = tp.evaluate_numpy(t, x, active, jacobian=True)
    for k in (0, 7):
        obs_pose, obs_target = rng.integers(0, 5, size=k), rng.integers(0, 2, size=k)
        got = tp.evaluate_rows(t, x, active, obs_pose, obs_target)
        assert got.J.shape == (3 * k, int(active.sum()))
        np.testing.assert_allclose(got.J, full.J[obs_pose, obs_target].reshape(3 * k, -1) if k else got.J,
                                   rtol=0, atol=1e-13)


def test_rows_split_over_threads_give_the_same_bits():
    """The observed rows' Jacobian split over two of numba's threads (the diagnosis' ``--threads``): the serial
    kernel's values bit for bit, for a batch large enough to be split."""
    if not tp.numba_enabled():
        pytest.skip("numba is not available")
    rng = np.random.default_rng(11)
    t = random_tape(rng, n=300)
    x = rng.normal(size=12) * 0.1
    active = rng.random(12) < 0.8
    obs_pose, obs_target = np.repeat(np.arange(300), 2), np.tile([1, 0], 300)
    serial = tp.evaluate_rows(t, x, active, obs_pose, obs_target)
    with tp.parallel_kernels(2):
        assert tp.chunks_for(t.n) == min(2, tp.kernel_threads())
        split = tp.evaluate_rows(t, x, active, obs_pose, obs_target)
    assert np.array_equal(split.J, serial.J) and np.array_equal(split.points, serial.points)


def test_residuals_use_the_rows_and_equal_the_prediction(kr360):
    """residuals() (rows only) = predict(jacobian=True) indexed at the observations, bit for bit."""
    from kinematics.measurements import Dataset
    from kinematics.model import FlexibleModel
    from kinematics.residuals import residuals

    rng = np.random.default_rng(4)
    model = FlexibleModel(kr360, "seed")
    model.registry.values[:] += rng.normal(size=len(model.registry)) * 1e-4
    q = rng.uniform(kr360.lower, kr360.upper, size=(6, kr360.dof)) * 0.5
    obs_pose, obs_target = np.repeat(np.arange(6), 2), np.tile([2, 0], 6)
    data = Dataset(robot=kr360.name, joint_names=[j.name for j in kr360.joints], pose_ids=[str(i) for i in range(6)],
                   q=q, target_names=[*kr360.target_names, "TCP"], obs_pose=obs_pose, obs_target=obs_target,
                   xyz=rng.normal(size=(12, 3)))
    pred = model.predict(q, frame="tracker", jacobian=True)
    res = residuals(model, data)
    np.testing.assert_array_equal(res.r, (pred.points[obs_pose, obs_target] - data.xyz).reshape(-1))
    np.testing.assert_array_equal(res.J, pred.J[obs_pose, obs_target].reshape(36, -1))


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


# ---------------------------------------------------------------------------------------------- frozen tape
needs_numba = pytest.mark.skipif(not tp.numba_enabled(), reason="the frozen tape and compiled gravity need numba")


@needs_numba
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frozen_tape_equals_the_full_evaluation_at_its_poses_and_its_jacobian_finite_differences(seed):
    rng = np.random.default_rng(seed)
    t = random_tape(rng)
    q0 = np.stack([t.base[k] for k in t.joint_op], axis=1)
    x = rng.normal(size=12) * 0.1
    ev = tp.evaluate_numpy(t, x, joint_jacobian=True)
    fr = tp.freeze(t, x, q0)
    p, R, J = fr.tcp(q0)
    assert np.allclose(p, ev.points[:, -1], atol=1e-12) and np.allclose(R, ev.R_tcp, atol=1e-12)
    assert ev.Jq is not None and np.allclose(J, ev.Jq, atol=1e-12)
    # this tape's factors do not depend on the joint values beside the motion: frozen = fresh anywhere
    dq = rng.normal(size=q0.shape) * 0.3
    moved = tp.Tape(**{**{f: getattr(t, f) for f in t.__dataclass_fields__}, "base": t.base.copy()})
    moved.base[t.joint_op] += dq.T
    ev2 = tp.evaluate_numpy(moved, x, joint_jacobian=True)
    p2, R2, J2 = fr.tcp(q0 + dq)
    assert np.allclose(p2, ev2.points[:, -1], atol=1e-12) and np.allclose(R2, ev2.R_tcp, atol=1e-12)
    assert ev2.Jq is not None and np.allclose(J2, ev2.Jq, atol=1e-12)
    h = 1e-6
    for j in range(q0.shape[1]):
        e = np.zeros(q0.shape[1])
        e[j] = h
        pp, Rp, _ = fr.tcp(q0 + dq + e)
        pm, Rm, _ = fr.tcp(q0 + dq - e)
        assert np.allclose((pp - pm) / (2 * h), J2[:, :3, j], atol=1e-7)
        w = (Rp @ np.swapaxes(Rm, -1, -2) - Rm @ np.swapaxes(Rp, -1, -2)) / (4 * h)  # skew of ω
        assert np.allclose(np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], -1), J2[:, 3:, j], atol=1e-7)


@needs_numba
@pytest.mark.parametrize("frame", ["world", "tracker"])
def test_frozen_calibrated_model_is_exact_at_its_poses_and_close_beside_them(kr360, frame):
    from kinematics.model import Context
    from kinematics.simulate import draw_truth, effects_for

    rng = np.random.default_rng(4)
    truth = draw_truth(kr360, effects_for(kr360, "seed+payload"), rng)
    q = rng.uniform(kr360.lower, kr360.upper, size=(40, kr360.dof))
    x = truth.registry.values
    fr = tp.freeze(truth.tape(q, Context(), x, frame), x, q)
    pred = truth.predict(q, frame=frame, joint_jacobian=True)
    p, R, J = fr.tcp(q)
    assert np.allclose(p, pred.points[:, -1], atol=1e-12) and np.allclose(R, pred.R_tcp, atol=1e-12)
    assert pred.Jq is not None and np.allclose(J, pred.Jq, atol=1e-10)
    # 1 mrad away: what it leaves out (encoder harmonics, the pose dependence of the gravity load) is slow
    dq = rng.normal(size=q.shape) * 1e-3
    gap = np.linalg.norm(fr.tcp(q + dq)[0] - truth.predict(q + dq, frame=frame).points[:, -1], axis=1)
    moved = np.linalg.norm(pred.points[:, -1] - truth.predict(q + dq, frame=frame).points[:, -1], axis=1)
    assert gap.max() < 2e-5 and gap.max() < 0.02 * moved.max() and gap.max() > 0
    # with its first-order pose dependence (forward differences of the tape along every joint): O(δq²)
    h, joints = 1e-6, np.arange(kr360.dof)
    q_all = np.concatenate([q] + [q + h * np.eye(kr360.dof)[j] for j in joints])
    lin = tp.freeze_linear(truth.tape(q_all, Context(), x, frame), x, q, joints, h)
    p_l, R_l, _ = lin.tcp(q)
    assert np.allclose(p_l, pred.points[:, -1], atol=1e-12) and np.allclose(R_l, pred.R_tcp, atol=1e-12)
    gap_l = np.linalg.norm(lin.tcp(q + dq)[0] - truth.predict(q + dq, frame=frame).points[:, -1], axis=1)
    assert gap_l.max() < 0.01 * gap.max()


@needs_numba
def test_compiled_gravity_load_equals_the_numpy_reference(kr360, tiago):
    from kinematics.gravity import gravity_load, gravity_wrench, nominal_chain

    rng = np.random.default_rng(5)
    for robot in (kr360, tiago):
        q = rng.uniform(robot.lower, robot.upper, size=(30, robot.dof))
        mass, com = rng.uniform(0, 200, 30), np.array([0.2, -0.03, 0.1])
        for deriv in (True, False):
            got = gravity_load(robot, q, mass, com, deriv)
            ref = gravity_wrench(robot, nominal_chain(robot, q), mass, com, deriv)
            for a, b in zip(got, ref, strict=True):
                assert a.shape == b.shape and np.allclose(a, b, rtol=1e-12, atol=1e-9 * np.abs(b).max(initial=1))


def _same_tape(a: tp.Tape, b: tp.Tape) -> bool:
    """Every field of two tapes equal (base and basis to 1e-12 of their size)."""
    from dataclasses import fields

    for f in fields(tp.Tape):
        u, v = getattr(a, f.name), getattr(b, f.name)
        if f.name in ("base", "basis"):
            if u.shape != v.shape or not np.allclose(u, v, rtol=1e-12, atol=1e-12 * (1 + np.abs(v).max(initial=0))):
                return False
        elif not np.array_equal(np.asarray(u), np.asarray(v)):
            return False
    return True


@needs_numba
@pytest.mark.parametrize("frame", ["world", "tracker"])
def test_tape_of_new_poses_from_the_recipe_equals_the_effects_build(kr360, frame):
    from kinematics.chain import build
    from kinematics.model import Context, FlexibleModel
    from kinematics.simulate import draw_truth, effects_for

    rng = np.random.default_rng(6)
    q0 = rng.uniform(kr360.lower, kr360.upper, size=(3, kr360.dof))
    q = rng.uniform(kr360.lower, kr360.upper, size=(25, kr360.dof))
    compiled = ["seed", "rigid", "seed+joint_harmonic@q2,q5(orders=2,3,30)+link_compliance@q3(entries=all)"]
    for spec in compiled + ["seed+payload", "seed+joint_error_map@q3", "full"]:
        truth = draw_truth(kr360, effects_for(kr360, spec), rng)
        x = truth.registry.values
        recipe = build(truth, q0, Context(), x, frame).recipe
        assert (recipe is not None) == (spec in compiled), spec
        ref = build(truth, q, Context(), x, frame).tape
        if recipe is not None:  # recorded at other poses: the structure does not depend on them
            assert _same_tape(recipe.tape_at(q), ref), spec
        assert _same_tape(truth.pose_tape(q, None, x, frame), ref), spec
    # per-pose conditions: the effects' build
    ctx = Context(temp_c=np.full(len(q), 25.0))
    model = FlexibleModel(kr360, "seed+thermal_expansion")
    x = model.registry.values
    assert _same_tape(model.pose_tape(q, ctx, x, frame), build(model, q, ctx, x, frame).tape)


@pytest.mark.parametrize("spec", ["seed", "seed+tracker_drift+payload+link_compliance@q3(entries=all)"])
def test_tracker_tape_from_the_registrations_world_tape_equals_a_fresh_build(kr360, spec, monkeypatch):
    """register() keeps the world-frame tape of the poses; the solve's tracker-frame tape is that tape with the
    tracker's factors in front, bit for bit a fresh build (tape, residuals, Jacobian): also after the tracker frame
    moved; never for other poses (other values, or the same array changed in place) nor once a value the tape
    depends on (payload × compliance) changed."""
    from conftest import VOLUME

    from kinematics import model as mod
    from kinematics.chain import build
    from kinematics.model import FlexibleModel
    from kinematics.poses import random_pose_set
    from kinematics.registration import register
    from kinematics.residuals import residuals
    from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

    rng = np.random.default_rng(8)
    truth = draw_truth(kr360, effects_for(kr360, spec), rng)
    data = simulate(kr360, random_pose_set(kr360, VOLUME, 30, np.radians(30), rng).q, truth, rng,
                    SimOptions(noise=15e-6, dropout=0.0)).data
    model = FlexibleModel(kr360, spec)
    register(model, data)
    frames: list[str] = []
    monkeypatch.setattr(mod, "build", lambda *a: frames.append(a[4]) or build(*a))

    def check(q: np.ndarray, reused: bool) -> None:
        fresh = FlexibleModel(kr360, spec)
        fresh.registry.values[:] = model.registry.values
        ctx, x = data.context(), model.registry.values
        frames.clear()
        got = model.tape(q, ctx, x, "tracker")
        assert frames == ([] if reused else ["tracker"])
        ref = build(fresh, q, ctx, x, "tracker").tape
        for f in ("kind", "axis", "const_R", "const_t", "base", "ptr", "param", "basis", "local", "local_param",
                  "local_point", "local_axis", "R_tool", "joint_op", "joint_is_rot", "names"):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
        a, b = model.predict(q, ctx, jacobian=True), fresh.predict(q, ctx, jacobian=True)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.J, b.J)

    check(data.q, reused=True)
    r, f = residuals(model, data), FlexibleModel(kr360, spec)
    f.registry.values[:] = model.registry.values
    ref = residuals(f, data)
    np.testing.assert_array_equal(r.r, ref.r)
    np.testing.assert_array_equal(r.J, ref.J)
    model.registry.values[model.registry.select("tracker_frame", "-")] += [1e-3, -2e-3, 5e-3, 1e-3, 2e-4, -1e-3]
    model.clear_cache()
    register(model, data)
    model.registry.values[model.registry.select("tracker_frame", "-")] += [1e-3, -2e-3, 5e-3, 1e-3, 2e-4, -1e-3]
    check(data.q, reused=True)  # the tracker frame moved since the registration: its values are not in the tape
    other = data.q.copy()
    other[4, 2] += 1e-6
    check(other, reused=False)
    model.clear_cache()
    register(model, data)
    data.q[4, 2] += 1e-6  # the registered poses changed in place
    check(data.q, reused=False)
    data.q[4, 2] -= 1e-6
    if "payload" in spec:
        model.clear_cache()
        register(model, data)
        assert len(model._tapes[0][1].depends)
        pl = model.payload_indices()
        assert pl is not None
        model.registry.values[pl[0]] += 5.0  # a value the tape depends on
        check(data.q, reused=False)
