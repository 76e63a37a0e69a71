"""The chain built by the effects into a tape equals the hand-written predict it replaced (the oracle)."""

import numpy as np
import pytest
from _oracle_model import FlexibleModel as Oracle

from kinematics.model import Context, FlexibleModel

CASES = [("kr360", "full+joint_harmonic(orders=2,3,31)+link_compliance(entries=all)+axis_wobble@q3", None),
         ("kr360", "payload+joint_compliance+link_compliance+encoder_eccentricity", "payload"),
         ("ur10", "full", None), ("tiago", "full", None)]


@pytest.mark.parametrize("robot_name,spec,ctx", CASES)
def test_tape_equals_the_oracle(request, robot_name, spec, ctx):
    r = request.getfixturevalue(robot_name)
    new, old = FlexibleModel(r, spec), Oracle(r, spec)
    assert new.registry.names == old.registry.names
    assert [p.unit for p in new.registry.params] == [p.unit for p in old.registry.params]
    rng = np.random.default_rng(0)
    x = old.registry.values + rng.normal(0, 1e-4, len(old.registry))
    q = rng.uniform(r.lower, r.upper, (7, r.dof))
    c = Context(time_s=np.linspace(0, 7200, 7), temp_c=np.linspace(19, 24, 7))
    if ctx == "payload":
        c = Context(payload_kg=np.where(np.arange(7) % 2 == 0, 150.0, np.nan))
    for frame in ("tracker", "world"):
        a = new.predict(q, c, values=x, jacobian=True, joint_jacobian=True, frame=frame)
        b = old.predict(q, c, values=x, jacobian=True, joint_jacobian=True, frame=frame)
        for f in ("points", "R_tcp", "J", "J_rot", "Jq"):
            u, v = getattr(a, f), getattr(b, f)
            assert np.abs(u - v).max() <= 1e-13 * max(np.abs(v).max(), 1.0), f"{frame} {f}"
