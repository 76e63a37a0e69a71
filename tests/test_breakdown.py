"""The remaining-gap breakdown recovers injected noise, repeatability, time and pose-dependent parts."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics.breakdown import describe, remaining_breakdown, repeat_groups
from kinematics.measurements import Dataset


def _data(rng: np.random.Generator, n: int = 600, repeats: int = 40, visits: int = 4, time: bool = False):
    q = rng.uniform(-2.5, 2.5, (n, 3))
    q[n - repeats * visits:] = np.repeat(q[:repeats], visits, axis=0) + rng.normal(0, 1e-5, (repeats * visits, 3))
    ids = [str(i) for i in range(n)]
    obs_pose = np.arange(n)
    t = np.linspace(0, 7200, n) if time else None
    d = Dataset("toy", ["a", "b", "c"], ids, q, ["T", "TCP"], obs_pose, np.zeros(n, dtype=int), np.zeros((n, 3)),
                time_s=t)
    return d


def test_parts_add_up_and_match_what_was_injected():
    rng = np.random.default_rng(1)
    d = _data(rng)
    sigma, rep, amp = 15e-6, 30e-6, 100e-6
    group = repeat_groups(d, np.ones(3, bool))
    assert len(np.unique(group)) == d.n_poses - 40 * 4  # 40 configurations measured 5 times in all
    pose = amp * np.stack([np.sin(3 * d.q[:, 1]), np.cos(2 * d.q[:, 1]), 0 * d.q[:, 1]], -1)
    # repeatability: a random offset per visit, the same at every reading of that visit (here 1 reading)
    e = pose + rng.normal(0, sigma, (d.n_obs, 3)) + rng.normal(0, rep / np.sqrt(3), (d.n_obs, 3))
    b = remaining_breakdown(d, e, sigma, np.ones(3, bool))
    parts = [b[k] or 0.0 for k in ("noise_mm", "repeatability_mm", "time_temperature_mm", "pose_dependent_mm",
                                   "other_mm")]
    assert np.sqrt(np.sum(np.square(parts))) == pytest.approx(b["remaining_rms_mm"], rel=1e-9)
    assert b["noise_mm"] == pytest.approx(np.sqrt(3) * sigma * 1e3)
    assert b["repeatability_mm"] == pytest.approx(rep * 1e3, rel=0.35)
    assert b["pose_dependent_mm"] == pytest.approx(np.sqrt(np.mean(np.sum(pose**2, 1))) * 1e3, rel=0.2)
    assert b["time_temperature_mm"] < 0.3 * b["pose_dependent_mm"]
    assert b["pose_dependent_where"][0]["factor"] == "b"
    assert "mm left" in describe(b) and "near b" in describe(b) and "carried" not in describe(b)
    b["pose_dependent_carrier"] = {"joint": "a", "share": 0.62, "driven_by": "b", "shares": {"a": 0.62}}
    assert ", carried by a's link (62 % of the rest)," in describe(b)
    b["pose_dependent_carrier"]["shares"] = {"a": 0.62, "b": 0.55, "c": 0.1}  # b within 1.2x: not told apart
    assert ", carried by a's link (62 % of the rest; b's 55 % close behind)," in describe(b)


def test_no_repeats_gives_null_repeatability_and_a_drift_is_time():
    rng = np.random.default_rng(2)
    d = _data(rng, repeats=0, time=True)
    drift = np.outer(d.time_s / 7200 - 0.5, [120e-6, 0, 0])
    e = drift + rng.normal(0, 15e-6, (d.n_obs, 3))
    b = remaining_breakdown(d, e, 15e-6, np.ones(3, bool))
    assert b["repeatability_mm"] is None and b["repeated_configurations"] == 0
    assert b["time_temperature_measured"] and "≤ " in describe(b)
    # time and pose are independent here: the drift is credited to time, not to the pose
    assert b["time_temperature_mm"] > 0.6 * np.sqrt(np.mean(np.sum(drift**2, 1))) * 1e3
    assert b["pose_dependent_mm"] < 0.5 * b["time_temperature_mm"]


def test_pure_noise_is_all_noise():
    rng = np.random.default_rng(3)
    d = _data(rng, repeats=0)
    e = rng.normal(0, 15e-6, (d.n_obs, 3))
    b = remaining_breakdown(d, e, 15e-6, np.ones(3, bool))
    assert b["pose_dependent_mm"] < 0.4 * b["noise_mm"]
    assert b["noise_mm"] == pytest.approx(b["remaining_rms_mm"], rel=0.1)


def test_shape_is_checked():
    d = _data(np.random.default_rng(0), n=50, repeats=0)
    with pytest.raises(ValueError, match=r"residuals must have shape \(50, 3\)"):
        remaining_breakdown(d, np.zeros((49, 3)), 1e-5, np.ones(3, bool))


def test_without_time_or_temperature_the_time_part_is_not_measured():
    rng = np.random.default_rng(4)
    d = _data(rng, repeats=0)
    b = remaining_breakdown(d, rng.normal(0, 15e-6, (d.n_obs, 3)), 15e-6, np.ones(3, bool))
    assert not b["time_temperature_measured"] and b["time_temperature_mm"] == 0.0
    assert "time/temperature not measured" in describe(b) and "≤ 0.000 time" not in describe(b)


def test_repeatability_of_pure_noise_is_not_resolved_and_its_bound_covers_a_real_one():
    """Revisits whose scatter is the noise alone (here the noise at those poses 10 % above the floor's σ, as a
    tracker's that grows with distance) give a point estimate that is not resolved above the noise, with a 95 %
    upper limit; a real repeatability of twice the noise is resolved and within its limit."""
    rng = np.random.default_rng(5)
    d = _data(rng, n=400, repeats=8, visits=3)
    sigma = 15e-6
    e = rng.normal(0, 1.1 * sigma, (d.n_obs, 3))
    b = remaining_breakdown(d, e, sigma, np.ones(3, bool))
    assert b["repeatability_resolved"] is False and b["repeatability_upper_mm"] >= b["repeatability_mm"]
    assert "not resolved above the noise" in describe(b)
    rep = 2 * sigma * np.sqrt(3)  # 3D
    e2 = e + rng.normal(0, rep / np.sqrt(3), (d.n_obs, 3))
    b2 = remaining_breakdown(d, e2, sigma, np.ones(3, bool))
    assert b2["repeatability_resolved"] is True and b2["repeatability_mm"] <= b2["repeatability_upper_mm"]
    assert b2["repeatability_upper_mm"] >= 0.6 * rep * 1e3
    assert f"{b2['repeatability_mm']:.3f} repeatability" in describe(b2)


def test_a_joint_that_hardly_moves_is_not_named_where_the_rest_lies():
    """A joint the poses move over less than 1° cannot drive a pose-dependent error: its values only stand for the
    poses (series D of the UR10 holds wrist_3 within 0.003°, whose bins had "explained" 42 % of the rest)."""
    rng = np.random.default_rng(4)
    d = _data(rng, repeats=0, visits=0)
    d.q[:, 2] = np.radians(0.5) * d.q[:, 1] / 2.5  # joint c: a 1° image of joint b
    e = 100e-6 * np.stack([np.sin(3 * d.q[:, 1]), np.cos(2 * d.q[:, 1]), 0 * d.q[:, 1]], -1)
    e += rng.normal(0, 15e-6, e.shape)
    where = [w["factor"] for w in remaining_breakdown(d, e, 15e-6, np.ones(3, bool))["pose_dependent_where"]]
    assert where[0] == "b" and "c" not in where
    d.q[:, 2] *= 1.1  # 1.1°: a joint that moves, named
    assert "c" in [w["factor"] for w in remaining_breakdown(d, e, 15e-6, np.ones(3, bool))["pose_dependent_where"]]


def test_the_jitter_of_a_joint_held_at_a_few_angles_does_not_stand_for_the_poses():
    """A joint held at −90, 0 and 90° (series D's wrist_3), its reading jittering by hundredths of a degree with the
    pose: bins narrower than 0.1° are merged, so its three angles are what is tested, and they carry nothing here."""
    rng = np.random.default_rng(6)
    d = _data(rng, repeats=0, visits=0)
    level = np.radians(rng.choice([-90.0, 0.0, 90.0], d.n_poses))
    d.q[:, 2] = level + np.radians(0.02) * np.tanh(d.q[:, 1])  # the jitter follows the pose
    e = 100e-6 * np.stack([np.sin(3 * d.q[:, 1]), np.cos(2 * d.q[:, 1]), 0 * d.q[:, 1]], -1)
    e += rng.normal(0, 15e-6, e.shape)
    b = remaining_breakdown(d, e, 15e-6, np.ones(3, bool))
    assert b["pose_dependent_where"][0]["factor"] == "b"
    # what three angles drawn at random explain by chance (0.75 with the jitter's quantile bins)
    assert all(w["share"] < 0.1 for w in b["pose_dependent_where"] if w["factor"] == "c")
    w = b["pose_dependent_where"][0]
    assert f"near b {w['range'][0]:.1f}…" in describe(b) or f"near b {w['range'][0]:.0f}…" in describe(b)
