"""Calibration: recovery of injected errors within σ for every preset, identifiability, outliers, term
selection, progress and cancellation, --from."""

import numpy as np
import pytest

from kinematics.calibrate import calibrate, select_terms
from kinematics.identifiability import RANK_TOL, _priority, analyse, analyse_normal, analyse_qr, correlations
from kinematics.model import FlexibleModel
from kinematics.poses import random_pose_set
from kinematics.residuals import residuals
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate
from kinematics.solver import Cancelled, SolveOptions, _normal, solve

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])


def _identifiable_truth(robot, spec, q, rng):
    """A hidden robot with errors only where the data can tell them apart (the rest at nominal)."""
    truth = draw_truth(robot, effects_for(robot, spec), rng)
    probe = simulate(robot, q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data
    m = FlexibleModel(robot, spec)
    ident = analyse(residuals(m, probe).J, m.registry.names)
    dep = {d.name for d in ident.dependent} | set(ident.unobservable)
    for name in dep:
        i = truth.registry.index(name)
        truth.registry.values[i] = truth.registry.params[i].nominal
    return truth, dep


@pytest.mark.parametrize("spec,n_poses", [("rigid", 150), ("seed", 200), ("full", 400)])
def test_recovers_injected_errors_within_sigma(kr360, spec, n_poses):
    rng = np.random.default_rng(5)
    ps = random_pose_set(kr360, VOLUME, n_poses, np.radians(35), rng)
    truth, dep = _identifiable_truth(kr360, spec, ps.q, rng)
    data = simulate(kr360, ps.q, truth, np.random.default_rng(6), SimOptions(noise=15e-6, dropout=0.0)).data
    cal = calibrate(FlexibleModel(kr360, spec), data, None)
    assert set(cal.result.fixed) == dep  # the solver names and fixes exactly the dependent parameters
    reg = cal.model.registry
    z = np.array([(reg.values[i] - truth.registry.values[truth.registry.index(reg.params[i].name)]) / reg.sigma[i]
                  for i in reg.active_indices])
    assert len(z) > 30 and np.all(np.isfinite(z))
    assert np.abs(z).max() < 4.5, f"worst |z| {np.abs(z).max():.2f}"
    assert 0.3 < np.mean(z**2) < 2.0
    assert cal.result.rms < 1.2 * np.sqrt(3) * 15e-6


def test_identifiability_names_dependent_parameters(kr360):
    # A rotation of link q1 about its own joint axis is the joint offset of q1; the rail's ΔA is the tracker frame.
    rng = np.random.default_rng(1)
    ps = random_pose_set(kr360, VOLUME, 40, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "none"), rng)
    data = simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6)).data
    m = FlexibleModel(kr360, "tracker_frame+joint_offset@q1+link_geometry@q1+rail_geometry")
    ident = analyse(residuals(m, data).J, m.registry.names)
    deps = {d.name: [a for a, _ in d.aliases] for d in ident.dependent}
    assert "joint_offset.q1.offset" in deps["link_geometry.q1.rz"]
    assert "rail_geometry.e1.x" in deps and "tracker_frame.-.x" in deps["rail_geometry.e1.x"]
    assert "joint_offset.q1.offset" not in deps and "tracker_frame.-.x" not in deps


def _rule(J, names, tol=RANK_TOL):
    """The identifiability rule spelled out: columns in priority order, each kept when its distance (least squares)
    from the kept columns before it exceeds tol (unit-norm columns); zero columns are neither."""
    norms = np.linalg.norm(J, axis=0)
    Js = J / np.where(norms > 0, norms, 1.0)
    kept: list[int] = []
    for j in sorted((i for i in range(len(names)) if norms[i] > 0), key=lambda i: (_priority(names[i]), i)):
        x = np.linalg.lstsq(Js[:, kept], Js[:, j], rcond=None)[0] if kept else np.zeros(0)
        if np.linalg.norm(Js[:, j] - Js[:, kept] @ x) > tol:
            kept.append(j)
    return sorted(kept)


def _assert_same(a, b):
    assert np.array_equal(a.keep, b.keep) and a.unobservable == b.unobservable
    assert [d.name for d in a.dependent] == [d.name for d in b.dependent]
    for da, db in zip(a.dependent, b.dependent, strict=True):
        assert [n for n, _ in da.aliases] == [n for n, _ in db.aliases]
        assert np.allclose([c for _, c in da.aliases], [c for _, c in db.aliases], rtol=0, atol=1e-9)
    assert a.condition == pytest.approx(b.condition, rel=1e-8)


@pytest.mark.parametrize("spec,n_poses", [("seed", 200), ("tracker_frame+joint_offset@q1+link_geometry@q1+"
                                                          "rail_geometry+payload", 40)])
def test_identifiability_from_the_normal_matrix_is_the_qr_answer(kr360, spec, n_poses):
    # the cheap analysis (normal matrix, proven on J) gives what QR gives and what the rule says, on the seed
    # model (36 of 90 parameters dependent or unseen) and a small rank-deficient one with zero columns (payload)
    rng = np.random.default_rng(7)
    ps = random_pose_set(kr360, VOLUME, n_poses, np.radians(35), rng)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    data = simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data
    m = FlexibleModel(kr360, spec)
    J = residuals(m, data).J
    names = m.registry.names
    fast, ref = analyse_normal(J, names), analyse_qr(J, names)
    assert fast is not None and len(fast.dependent) > 3
    _assert_same(fast, ref)
    assert fast.keep.tolist() == _rule(J, names)
    _assert_same(analyse(J, names, gram=J.T @ J), ref)


def test_identifiability_a_zero_column_hides_nothing():
    # a zero column takes no direction from the ones after it (QR of all columns took a row with it)
    J = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0], [0.0, 0.0, 0.0]])
    names = ["joint_offset.a.offset", "link_geometry.a.x", "link_geometry.a.y"]
    for ident in (analyse(J, names), analyse_qr(J, names)):
        assert ident.keep.tolist() == [1, 2] and ident.dependent == [] and ident.unobservable == [names[0]]


def test_identifiability_the_normal_matrix_declines_what_it_cannot_tell():
    # a column 3e-7 away from another (kept: above tol, but below what the normal matrix resolves) and an exact
    # combination: the normal matrix declines, QR decides, as the rule does
    rng = np.random.default_rng(2)
    J = rng.normal(size=(300, 6))
    J[:, 4] = J[:, 1] - 0.5 * J[:, 2]
    u = rng.normal(size=300)
    u -= J[:, 0] * (J[:, 0] @ u) / (J[:, 0] @ J[:, 0])
    J[:, 5] = J[:, 0] / np.linalg.norm(J[:, 0]) + 3e-7 * u / np.linalg.norm(u)
    names = [f"link_geometry.l{i}.x" for i in range(6)]
    assert analyse_normal(J, names) is None
    ident = analyse(J, names)
    assert ident.keep.tolist() == _rule(J, names) == [0, 1, 2, 3, 5]
    assert [d.name for d in ident.dependent] == ["link_geometry.l4.x"]
    assert dict(ident.dependent[0].aliases) == pytest.approx({"link_geometry.l1.x": np.linalg.norm(J[:, 1]) /
                                                             np.linalg.norm(J[:, 4]),
                                                             "link_geometry.l2.x": -0.5 * np.linalg.norm(J[:, 2]) /
                                                             np.linalg.norm(J[:, 4])}, rel=1e-9)


def test_normal_matrix_from_jtj_less_the_downweighted_rows():
    rng = np.random.default_rng(3)
    J, r = rng.normal(size=(60, 5)), rng.normal(size=60)
    w = np.ones(20)
    w[[3, 11]] = [0.4, 0.0]
    G, pr = rng.normal(size=(2, 5)), rng.normal(size=2)
    direct = _normal(J, r, w, G, pr, 0.3)
    for got, want in zip(_normal(J, r, w, G, pr, 0.3, J.T @ J), direct, strict=True):
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12)


def test_correlations_are_the_strongest_pairs_of_the_covariance():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(60, 14))
    A[:, 5] = 0.9 * A[:, 2] + 0.1 * A[:, 5]  # two strongly correlated pairs among weak ones
    A[:, 9] = -0.8 * A[:, 1] + 0.2 * A[:, 9]
    cov = np.linalg.inv(A.T @ A)
    names = [f"p{i}" for i in range(14)]
    sd = np.sqrt(np.diag(cov))
    C = cov / np.outer(sd, sd)
    pairs = sorted((-abs(C[i, j]), i, j) for i in range(14) for j in range(i + 1, 14))
    for top in (1, 5, 10, 91, 200):
        got = correlations(cov, names, top)
        want = pairs[:top]
        assert [(g["a"], g["b"]) for g in got] == [(names[i], names[j]) for _, i, j in want]
        assert [g["correlation"] for g in got] == [round(float(C[i, j]), 4) for _, i, j in want]
    assert correlations(cov, names, 0) == []


def test_outliers_flagged_and_do_not_bend_the_fit(kr360):
    rng = np.random.default_rng(3)
    ps = random_pose_set(kr360, VOLUME, 150, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    sim = simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, outliers=0.02, dropout=0.0))
    assert len(sim.outliers) >= 3
    cal = calibrate(FlexibleModel(kr360, "seed"), sim.data, None)
    flagged = {(p, t) for p, t, _ in cal.result.outliers}
    assert flagged == set(sim.outliers)
    assert cal.result.rms < 1.2 * np.sqrt(3) * 15e-6


def test_progress_and_cancellation(kr360):
    rng = np.random.default_rng(4)
    ps = random_pose_set(kr360, VOLUME, 60, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    data = simulate(kr360, ps.q, truth, rng, SimOptions()).data
    model = FlexibleModel(kr360, "seed")
    before = model.registry.values.copy()
    calls: list[tuple[int, float, float]] = []

    def stop() -> bool:
        return len(calls) >= 2

    with pytest.raises(Cancelled):
        solve(model, data, SolveOptions(), progress=lambda i, c, s: calls.append((i, c, s)), should_stop=stop)
    assert len(calls) == 2 and calls[1][1] <= calls[0][1]
    assert np.array_equal(model.registry.values, before)  # a cancelled run leaves nothing half-fitted


def test_term_selection_keeps_real_terms_and_drops_absent_ones(kr360):
    rng = np.random.default_rng(9)
    ps = random_pose_set(kr360, VOLUME, 150, np.radians(35), rng)
    truth = draw_truth(kr360, effects_for(kr360, "rigid+joint_compliance@q2,q3"), rng)
    data = simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data
    model = FlexibleModel(kr360, "rigid+joint_compliance@q2,q3+encoder_eccentricity@q2,q3,q5")
    solve(model, data)
    log = select_terms(model, data)
    dropped = {e["term"] for e in log if e["action"] == "dropped"}
    kept = {e["term"] for e in log if e["action"] == "kept"}
    assert {"joint_compliance@q2", "joint_compliance@q3"} <= kept
    assert len(dropped & {"encoder_eccentricity@q2", "encoder_eccentricity@q3", "encoder_eccentricity@q5"}) >= 2
    assert all(e["delta_bic_if_dropped"] > 0 for e in log if e["action"] == "kept")


def test_refit_tracker_frame_from_earlier_calibration(kr360):
    rng = np.random.default_rng(12)
    ps = random_pose_set(kr360, VOLUME, 200, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    first = simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data
    cal = calibrate(FlexibleModel(kr360, "seed"), first, None)
    # The tracker is moved: 40 poses measured from its new place.
    moved = truth.registry.copy()
    it = truth.registry.select("tracker_frame")
    moved.values[it] += np.array([0.3, -0.2, 0.05, 0.02, -0.01, 0.03])
    truth.registry = moved
    again = simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data
    few, rest = again.subset(np.arange(40)), again.subset(np.arange(40, again.n_poses))
    model = cal.model
    model.registry.active[:] = False
    model.registry.active[it] = True
    from kinematics.registration import register
    register(model, few, solve_targets=False)
    res = solve(model, few)
    assert res.fixed == [] and int(model.registry.active.sum()) == 6
    assert res.rms < 1.3 * np.sqrt(3) * 15e-6
    # the other 160 poses, measured from the new place, are predicted at the noise floor
    from kinematics.residuals import rms_3d
    assert rms_3d(residuals(model, rest, jacobian=False).r) < 1.3 * np.sqrt(3) * 15e-6


def test_holdout_from_another_tracker_station(kr360):
    rng = np.random.default_rng(14)
    ps = random_pose_set(kr360, VOLUME, 220, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    train = simulate(kr360, ps.q[:150], truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data
    it = truth.registry.select("tracker_frame")
    truth.registry.values[it] += np.array([0.8, -0.5, 0.1, 0.01, 0.02, -0.05])  # the tracker was moved
    hold = simulate(kr360, ps.q[150:], truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data
    same = calibrate(FlexibleModel(kr360, "seed"), train, hold).report["holdout"]
    refit = calibrate(FlexibleModel(kr360, "seed"), train, hold, holdout_tracker="refit").report["holdout"]
    assert same["calibrated"]["all_targets"]["rms_mm"] > 100
    assert refit["tracker"] == "refit" and refit["calibrated"]["targets"]["rms_mm"] < 1.3 * np.sqrt(3) * 0.015
    with pytest.raises(ValueError, match="holdout_tracker must be 'same' or 'refit'"):
        calibrate(FlexibleModel(kr360, "rigid"), train, hold, holdout_tracker="other")


def test_cockpit_command_runs_blas_on_one_thread(tmp_path):
    # without OPENBLAS_NUM_THREADS, `cockpit` itself limits numpy's and scipy's OpenBLAS to one thread
    import ast
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    code = ("import io, contextlib\nfrom app.cli import main\nwith contextlib.redirect_stdout(io.StringIO()):\n"
            "    main(['robots'])\nfrom threadpoolctl import threadpool_info\n"
            "print(sorted({(i['prefix'], i['num_threads']) for i in threadpool_info() if i['user_api'] == 'blas'}))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120, check=True)
    libs = ast.literal_eval(out.stdout.strip())
    assert libs and all(n == 1 for _, n in libs), libs


def test_cockpit_command_keeps_freed_memory(tmp_path):
    # after `cockpit` set the process up, an 80 MB array freed and made again reuses its pages instead of faulting
    # in a fresh mapping each time (on glibc; thousands of page faults, each zeroing a page, without it)
    import os
    import subprocess
    import sys
    code = ("import io, contextlib, resource\nimport numpy as np\nfrom app.cli import main\n"
            "a = np.ones((10_000, 1_000))\n"
            "def churn():\n    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
            "    for _ in range(10):\n        b = a * 2.0; del b\n"
            "    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0\n"
            "before = churn()\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n    main(['robots'])\n"
            "churn()\nprint(before, churn())")
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ), capture_output=True, text=True,
                         timeout=120, check=True)
    before, after = map(int, out.stdout.split())
    if before < 100:
        pytest.skip(f"this libc reuses freed pages by itself ({before} page faults)")
    assert after < 0.05 * before, (before, after)


def test_seeded_split_keeps_a_configurations_visits_together(kr360):
    """Review of issue 10: the seeded split drew poses one by one, so a revisited configuration landed on both sides
    (series D, half held out: 34 of 316 held-out poses had their very configuration in training — not poses that
    played no part) or never twice in the held-out half (the breakdown's repeatability then null: 1 split in 8 of a
    `cockpit poses` set). Now visits stay together and at least one repeated configuration is held out; without
    repeats the split is the one it always was."""
    from kinematics.calibrate import split_holdout
    from kinematics.poses import add_repeats

    rng = np.random.default_rng(0)
    ps = add_repeats(kr360, random_pose_set(kr360, VOLUME, 60, np.radians(30), rng), configs=3, visits=3)
    data = simulate(kr360, ps.q, draw_truth(kr360, effects_for(kr360, "rigid"), rng), rng, SimOptions()).data
    key = [tuple(np.round(q, 9)) for q in data.q]
    for seed in range(40):
        train, hold, ids = split_holdout(data, 0.5, seed)
        held = set(ids)
        side = {}
        for pid, k in zip(data.pose_ids, key, strict=True):
            side.setdefault(k, set()).add(pid in held)
        assert all(len(s) == 1 for s in side.values()), seed  # no configuration on both sides
        assert sum(1 for k in set(key) if key.count(k) > 1 and True in side[k]) >= 1, seed
        assert abs(hold.n_poses - data.n_poses / 2) <= 3 and train.n_poses + hold.n_poses == data.n_poses
    q1 = random_pose_set(kr360, VOLUME, 40, np.radians(30), rng).q
    single = simulate(kr360, q1, draw_truth(kr360, effects_for(kr360, "rigid"), rng), rng, SimOptions()).data
    rng = np.random.default_rng(7)
    want = np.sort(rng.choice(single.n_poses, size=int(round(0.2 * single.n_poses)), replace=False))
    assert split_holdout(single, 0.2, 7)[2] == [single.pose_ids[i] for i in want]


def test_a_warm_start_with_less_damping_reaches_the_same_fit(kr360):
    # SolveOptions.damping: the diagnosis' chosen candidate is solved from its least-squares fit with λ = 1e-12;
    # from a fit, the robust solve's optimum is the same as with the default 1e-6 (on series A's 1,070-parameter
    # models in 11 iterations instead of 16; here, well conditioned, in as many)
    rng = np.random.default_rng(3)
    ps = random_pose_set(kr360, VOLUME, 150, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    data = simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, outliers=0.02, dropout=0.0)).data
    start = calibrate(FlexibleModel(kr360, "seed"), data, None).model
    start.registry.values[start.registry.active] *= 1.0 + 1e-3 * rng.normal(size=int(start.registry.active.sum()))
    runs = []
    for lam in (1e-6, 1e-12):
        m = start.with_effects([])
        runs.append((m, solve(m, data, SolveOptions(sigma_ref=15e-6, damping=lam))))
    (m6, r6), (m12, r12) = runs
    assert r6.converged and r12.converged and r12.iterations <= r6.iterations
    act = m6.registry.active_indices
    z = (m12.registry.values[act] - m6.registry.values[act]) / m6.registry.sigma[act]
    assert np.abs(z).max() < 0.05 and r12.cost == pytest.approx(r6.cost, rel=1e-6)
