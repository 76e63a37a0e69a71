"""Every effect's analytic Jacobian against central finite differences, on random poses and values.

The effects come from the registry: an effect added there is checked here without a line of this file changing
(its options for the test: ``Effect.test_options``; its step: ``Effect.fd_step``).
"""

import numpy as np
import pytest

from kinematics.effects import REGISTRY
from kinematics.model import Context, FlexibleModel

ALL = [e.name for e in REGISTRY]


def _spec(names) -> str:
    """A spec of the effects ``names``, each with its test options."""
    by = {e.name: e for e in REGISTRY}
    return "+".join(n + (f"({by[n].test_options})" if by[n].test_options else "") for n in names)


def _steps(model: FlexibleModel) -> np.ndarray:
    return np.array([e.kind.fd_step(model.decls[i]) for e in model.effects for i in model.indices(e)])


def _fd_check(model: FlexibleModel, q, ctx, rng, effect: str):
    reg = model.registry
    steps = _steps(model)
    reg.values = reg.values + rng.normal(0, 1, len(reg)) * steps * 50
    sel = reg.select(effect)
    assert len(sel) > 0
    reg.active[:] = False
    reg.active[sel] = True
    pred = model.predict(q, ctx, jacobian=True)
    assert pred.J.shape == pred.points.shape + (len(sel),)
    assert np.abs(pred.J).max() > 0, f"{effect}: the Jacobian is identically zero"
    v0 = reg.values.copy()
    for c, i in enumerate(sel):
        h = steps[i]
        vp, vm = v0.copy(), v0.copy()
        vp[i] += h
        vm[i] -= h
        pp = model.predict(q, ctx, values=vp)
        pm = model.predict(q, ctx, values=vm)
        fd = (pp.points - pm.points) / (2 * h)
        # relative error, with a floor of 1e-12 m of point motion over the step (columns that are truly ~0)
        err = np.abs(fd - pred.J[..., c]).max()
        tol = 2e-5 * np.abs(fd).max() + 1e-12 / h
        assert err <= tol, f"{reg.params[i].name}: error {err:.2e} > {tol:.2e}"
        # TCP rotation Jacobian: R(v+h) R(v-h)^T ≈ exp(2h ω)
        dR = pp.R_tcp @ np.swapaxes(pm.R_tcp, -1, -2)
        w = np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], -1) / 2
        fd_w = w / (2 * h)
        assert np.abs(fd_w - pred.J_rot[..., c]).max() <= 2e-5 * max(np.abs(fd_w).max(), 1e-9) + 1e-12


@pytest.mark.parametrize("effect", ALL)
def test_jacobian_every_effect_kr360(kr360, effect):
    rng = np.random.default_rng(sum(map(ord, effect)))
    model = FlexibleModel(kr360, _spec(ALL))
    q = rng.uniform(kr360.lower, kr360.upper, size=(12, kr360.dof))
    ctx = Context(time_s=np.linspace(0, 7200, 12), temp_c=np.linspace(19, 24, 12),
                  direction=rng.choice([-1.0, 0.0, 1.0], size=q.shape), temp_joint_c=rng.uniform(20, 45, q.shape))
    _fd_check(model, q, ctx, rng, effect)


def test_jacobian_thermal_gradient_from_motor_temperatures(kr360, ur10):
    # the motor-side mode (tau=motor) reads the per-axis temperatures; the registry test runs the warm-up mode
    from kinematics.effects.thermal_gradient import ThermalGradient

    for robot in (kr360, ur10):
        rng = np.random.default_rng(4)
        q = rng.uniform(robot.lower, robot.upper, size=(10, robot.dof))
        ctx = Context(temp_c=np.linspace(19, 22, 10), temp_joint_c=rng.uniform(20, 45, q.shape))
        _fd_check(FlexibleModel(robot, f"rigid+{ThermalGradient.name}(tau=motor)"), q, ctx, rng, ThermalGradient.name)


@pytest.mark.parametrize("effect", ["joint_compliance", "link_compliance", "payload", "encoder_eccentricity"])
def test_jacobian_with_per_pose_payload(kr360, effect):
    rng = np.random.default_rng(7)
    model = FlexibleModel(kr360, "payload+joint_compliance+link_compliance+encoder_eccentricity")
    q = rng.uniform(kr360.lower, kr360.upper, size=(10, kr360.dof))
    payload = np.where(np.arange(10) % 2 == 0, 150.0, np.nan)  # half the poses weigh their payload
    _fd_check(model, q, Context(payload_kg=payload), rng, effect)


@pytest.mark.parametrize("robot_name", ["ur10", "tiago"])
def test_jacobian_full_other_robots(request, robot_name):
    robot = request.getfixturevalue(robot_name)
    rng = np.random.default_rng(11)
    model = FlexibleModel(robot, "full")
    q = rng.uniform(robot.lower, robot.upper, size=(8, robot.dof))
    for effect in ("link_geometry", "joint_compliance", "link_compliance", "smr_offset", "thermal_expansion"):
        _fd_check(FlexibleModel(robot, "full"), q, Context(temp_c=np.full(8, 23.0)), rng, effect)
    assert len(model.registry) > 100


def test_batch_equals_single_pose(kr360):
    rng = np.random.default_rng(5)
    model = FlexibleModel(kr360, "full")
    model.registry.values += rng.normal(0, 1e-5, len(model.registry))
    q = rng.uniform(kr360.lower, kr360.upper, size=(6, kr360.dof))
    batch = model.predict(q, jacobian=True)
    for k in range(6):
        one = model.predict(q[k:k + 1], jacobian=True)
        assert np.allclose(one.points[0], batch.points[k], atol=1e-13)
        assert np.allclose(one.J[0], batch.J[k], atol=1e-12)


def test_compliance_sags_under_payload(kr360):
    # A positive joint compliance at q2 must let a heavier payload drop the TCP (physics, sign check).
    model = FlexibleModel(kr360, "joint_compliance@q2+payload")
    model.registry.values[model.registry.index("joint_compliance.q2.c")] = 5e-8
    q = kr360.to_si(np.array([[1000, 90, 20, 10, 0, 30, 0]]))
    light = model.predict(q, Context(payload_kg=np.array([0.0])), frame="world").points[0, -1]
    heavy = model.predict(q, Context(payload_kg=np.array([400.0])), frame="world").points[0, -1]
    assert heavy[2] < light[2] - 1e-4


def test_dense_and_sparse_jacobian_assembly_agree(kr360):
    # With every parameter of `full` active the model scatters factor by factor; with one effect active it uses
    # one dense product. Both must give the same columns (the dense path is finite-difference checked above).
    rng = np.random.default_rng(3)
    model = FlexibleModel(kr360, "full")
    model.registry.values += rng.normal(0, 1e-5, len(model.registry))
    q = rng.uniform(kr360.lower, kr360.upper, size=(5, kr360.dof))
    ctx = Context(time_s=np.arange(5.0) * 600, temp_c=np.linspace(19, 23, 5))
    full = model.predict(q, ctx, jacobian=True)
    for effect in ("link_compliance", "joint_error_map", "payload"):
        sel = model.registry.select(effect)
        model.registry.active[:] = False
        model.registry.active[sel] = True
        part = model.predict(q, ctx, jacobian=True)
        assert np.allclose(part.J, full.J[..., sel], rtol=1e-10, atol=1e-14)
        assert np.allclose(part.J_rot, full.J_rot[..., sel], rtol=1e-10, atol=1e-14)
        model.registry.active[:] = True


def test_no_poses_predict_empty_arrays(kr360):
    model = FlexibleModel(kr360, "seed")
    pred = model.predict(np.zeros((0, kr360.dof)), jacobian=True, joint_jacobian=True)
    assert pred.points.shape == (0, 4, 3) and pred.R_tcp.shape == (0, 3, 3)
    assert pred.J.shape == (0, 4, 3, len(model.registry)) and pred.Jq.shape == (0, 6, kr360.dof)


def test_kept_tape_follows_values_poses_and_conditions(kr360):
    # the tape of a set of poses is kept while the values change (linear), but rebuilt for new poses, new
    # conditions, and new payload or compliance values when both are in the model (their product is linearised)
    rng = np.random.default_rng(9)
    spec = "payload+joint_compliance+link_compliance+thermal_expansion"
    model, fresh = FlexibleModel(kr360, spec), FlexibleModel(kr360, spec)
    q = rng.uniform(kr360.lower, kr360.upper, size=(6, kr360.dof))
    ctx = Context(temp_c=np.full(6, 25.0))
    x0 = model.registry.values + rng.normal(0, 1e-7, len(model.registry))
    for change in ("mass", "compliance", "alpha", "poses", "temperature"):
        kept = model.tape(q, ctx, x0)
        x, q2, c2 = x0.copy(), q.copy(), ctx
        if change == "mass":
            x[model.registry.index("payload.-.mass")] += 50.0
        elif change == "compliance":
            x[model.registry.index("joint_compliance.q2.c")] *= 3
        elif change == "alpha":
            x[model.registry.index("thermal_expansion.q3.alpha")] = 2e-5
        elif change == "poses":
            q2[0, 1] += 0.1
        else:
            c2 = Context(temp_c=np.full(6, 30.0))
        got = model.predict(q2, c2, values=x, jacobian=True)
        fresh.clear_cache()
        want = fresh.predict(q2, c2, values=x, jacobian=True)
        assert np.array_equal(got.points, want.points) and np.array_equal(got.J, want.J), change
        assert (model.tape(q2, c2, x) is kept) == (change == "alpha"), change
