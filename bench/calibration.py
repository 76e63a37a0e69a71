"""Calibration benchmarks on the default robot: accuracy, poses needed, solver speed, compensated IK.

    python bench/calibration.py [--quick] [--only accuracy,poses,speed,refit,ik]

- accuracy: truth = rigid errors + encoder eccentricity + joint compliance at q2, q3, σ = 15 µm, 200 poses,
  ``seed`` model → held-out 3σ beside the noise-only limit (the same pipeline fed data of a robot that the
  model describes exactly apart from noise: truth = the ``seed`` model). Aim ≤ 1.15×.
- poses needed: optimal vs random pose sets, held-out 3σ against N = 30 … 200 (aim: optimal reaches the
  random-200 accuracy with ≤ 70 poses). Held-out accuracy is shown against the measurements and against the
  true (noise-free) positions, which is what the calibration itself is worth.
- design ratio: optimal 60 vs random 200 poses, held-out 3σ against the true positions of 300 poses inside the
  working volume (drawn apart; never used to choose a pose: I-optimal weighs the candidate pool), the median
  over ``--draws`` (default 10) draws of the pose sets and the noise, D- and I-optimal, with and without the
  default revisits (66 vs 206 poses); beside each, what linear theory predicts (the prediction variance over the
  held-out poses) and the least any 60-pose design of the pool could reach (``kinematics.poses.i_bound``; aim:
  ≤ 1.2×).
- speed: the full ``seed`` solve against scipy.optimize.least_squares on the same residuals with its 2-point
  finite-difference Jacobian, in one run, as a ratio (aim ≥ 20×); iterations, evaluations and the time of the
  identifiability analysis (from the normal matrix, as solve runs it, and by QR).
- refit: iterations per refit of a converged model with one candidate effect added, as the diagnosis does it
  (aim ≤ 8): a simulated cell of the default robot, and the real UR10 (series C, seeded half, rigid baseline)
  when ../shared/data is there.
- IK: compensated IK (closed-form nominal branch + Newton rounds on the frozen calibrated chain) poses per second
  in batch (wall and CPU time, best of 3, one thread and the opt-in two kernel threads), model evaluations,
  single-call latency and CPU time, beside one nominal pinocchio FK call; the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.optimize

from kinematics.calibrate import calibrate
from kinematics.compensate import compensated_ik
from kinematics.model import FlexibleModel
from kinematics.poses import (
    add_repeats,
    d_optimal,
    i_bound,
    i_optimal,
    identification_rows,
    optimal_pose_set,
    prediction_variance,
    random_pose_set,
)
from kinematics.registration import register
from kinematics.residuals import residuals
from kinematics.robot import load_robot
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate
from kinematics.solver import SolveOptions, solve
from kinematics.threads import limit_blas_threads
from kinematics.transforms import make_T

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])  # 4 m × 1.7 m × 2 m beside the rail [m]
ORIENT = np.radians(35)
SIGMA = 15e-6
ACCURACY_TRUTH = "rigid+encoder_eccentricity+joint_compliance@q2,q3"


def three_sigma(e: np.ndarray) -> float:
    """3σ [mm] of 3D errors (K, 3) [m]: three times the pooled per-axis σ."""
    return float(3 * np.sqrt(np.mean(np.sum(e**2, axis=1)) / 3) * 1e3)


def held_out(model, truth, hold) -> tuple[float, float]:
    """Held-out 3σ [mm] against the measurements and against the true positions."""
    pred = model.predict(hold.q, hold.context(), frame="tracker").points[hold.obs_pose, hold.obs_target]
    true = truth.predict(hold.q, hold.context(), frame="tracker").points[hold.obs_pose, hold.obs_target]
    return three_sigma(pred - hold.xyz), three_sigma(pred - true)


def run_pipeline(robot, truth_spec: str, n_train: int, seed: int, q_train=None, n_hold: int = 300):
    rng = np.random.default_rng(seed)
    truth = draw_truth(robot, effects_for(robot, truth_spec), rng)
    if q_train is None:
        q_train = random_pose_set(robot, VOLUME, n_train, ORIENT, rng).q
    q_hold = random_pose_set(robot, VOLUME, n_hold, ORIENT, np.random.default_rng(seed + 1000)).q
    opts = SimOptions(noise=SIGMA, dropout=0.0)
    train = simulate(robot, q_train, truth, rng, opts).data
    hold = simulate(robot, q_hold, truth, rng, opts).data
    cal = calibrate(FlexibleModel(robot, "seed"), train, None)
    return held_out(cal.model, truth, hold)


def bench_accuracy(robot, reps: int) -> None:
    print("== accuracy: 200 poses, σ = 15 µm, seed model; held-out 300 poses (3σ of 3D SMR error, mm)")
    ours, limit = [], []
    for s in range(reps):
        ours.append(run_pipeline(robot, ACCURACY_TRUTH, 200, 100 + s))
        limit.append(run_pipeline(robot, "seed", 200, 100 + s))
    o, lim = np.mean(ours, axis=0), np.mean(limit, axis=0)
    print(f"{'':<34}{'vs measured':>12}{'vs true':>10}")
    print(f"{'truth: ' + ACCURACY_TRUTH:<34}{o[0]:>12.4f}{o[1]:>10.4f}")
    print(f"{'noise-only limit (truth = seed)':<34}{lim[0]:>12.4f}{lim[1]:>10.4f}")
    print(f"ratio (vs measured): {o[0] / lim[0]:.3f}   (aim ≤ 1.15; {reps} repetitions)")
    benchjson.figure("accuracy: held-out 3σ over the noise-only limit", round(o[0] / lim[0], 4), "", "≤ 1.15")


def bench_poses(robot, counts: list[int], reps: int) -> None:
    print("== poses needed: held-out 3σ [mm] (vs measured / vs true) against the number of poses")
    print(f"{'N':>5}{'random':>20}{'optimal':>20}")
    res: dict[str, dict[int, np.ndarray]] = {"random": {}, "optimal": {}}
    for n in counts:
        row = []
        for method in ("random", "optimal"):
            vals = []
            for s in range(reps):
                rng = np.random.default_rng(300 + s)
                if method == "random":
                    q = random_pose_set(robot, VOLUME, n, ORIENT, rng).q
                else:
                    q = optimal_pose_set(robot, VOLUME, n, ORIENT, rng, spec="seed").q
                vals.append(run_pipeline(robot, ACCURACY_TRUTH, n, 300 + s, q_train=q))
            res[method][n] = np.mean(vals, axis=0)
            row.append(f"{res[method][n][0]:>9.4f} / {res[method][n][1]:.4f}")
        print(f"{n:>5}" + "".join(f"{c:>20}" for c in row))
    ref = res["random"][max(counts)][1]
    reach = [n for n in counts if res["optimal"][n][1] <= ref]
    print(f"random-{max(counts)} accuracy vs true: {ref:.4f} mm; the optimal set reaches it with "
          + (f"{min(reach)} poses" if reach else f"more than {max(counts)} poses") + " (aim ≤ 70)")


def bench_design_ratio(robot, draws: int, n_opt: int = 60, n_rand: int = 200) -> None:
    """Median over draws of the held-out 3σ (vs true) ratio, optimal n_opt : random n_rand (see the docstring)."""
    from kinematics.identifiability import analyse
    from kinematics.spec import parse_spec

    print(f"== design ratio: optimal {n_opt} vs random {n_rand} poses, held-out 3σ vs true (300 poses inside the "
          f"volume, never used to choose), median over {draws} draws of the pose sets and the noise")
    model = FlexibleModel(robot, parse_spec(robot, "seed"))
    ratios: dict[str, list[float]] = {}
    theory: dict[str, list[float]] = {}
    bound: list[float] = []
    for s in range(draws):
        seed = 500 + s
        rng = np.random.default_rng(seed)
        pool = random_pose_set(robot, VOLUME, 5 * n_opt, ORIENT, rng)
        rows = identification_rows(model, pool.q, pool.visible)
        keep = analyse(rows.reshape(-1, rows.shape[-1]), model.registry.names).keep
        rows = rows[:, :, keep]
        rnd = random_pose_set(robot, VOLUME, n_rand, ORIENT, np.random.default_rng(seed + 2000))
        hold = random_pose_set(robot, VOLUME, 300, ORIENT, np.random.default_rng(seed + 1000))
        hold_rows = identification_rows(model, hold.q, hold.visible)[:, :, keep]  # theory only, never to choose
        t_rand = prediction_variance(identification_rows(model, rnd.q, rnd.visible)[:, :, keep], hold_rows)
        bound.append(float(np.sqrt(i_bound(rows, n_opt, rows)[0] / t_rand)))
        picks = {"D": d_optimal(rows, n_opt)[0], "I": i_optimal(rows, n_opt, rows)[0]}
        for revisits in (False, True):
            r_ps = add_repeats(robot, rnd) if revisits else rnd
            ref = run_pipeline(robot, ACCURACY_TRUTH, len(r_ps.q), seed, q_train=r_ps.q)[1]
            for crit, idx in picks.items():
                ps = type(pool)(pool.q[idx], pool.visible[idx], 0.0)
                o_ps = add_repeats(robot, ps) if revisits else ps
                got = run_pipeline(robot, ACCURACY_TRUTH, len(o_ps.q), seed, q_train=o_ps.q)[1]
                key = f"{crit}, {'with' if revisits else 'no'} revisits ({len(o_ps.q)} vs {len(r_ps.q)} poses)"
                ratios.setdefault(key, []).append(got / ref)
                if not revisits:
                    theory.setdefault(crit, []).append(float(np.sqrt(prediction_variance(rows[idx], hold_rows)
                                                                     / t_rand)))
    print(f"{'criterion':<40}{'median':>8}{'range':>16}{'linear theory':>15}")
    for key, v in ratios.items():
        th = f"{np.median(theory[key[0]]):.3f}" if "no revisits" in key else ""
        print(f"{key:<40}{np.median(v):>8.3f}{f'{min(v):.2f}-{max(v):.2f}':>16}{th:>15}")
    print(f"the least any {n_opt}-pose design of the pool can reach (linear theory, continuous relaxation): "
          f"median {np.median(bound):.3f} (range {min(bound):.3f}-{max(bound):.3f}); aim ≤ 1.2, moonshot 1.1")


def bench_speed(robot) -> None:
    print("== speed: the seed solve, analytic Jacobian (ours) vs scipy least_squares with 2-point FD")
    rng = np.random.default_rng(7)
    truth = draw_truth(robot, effects_for(robot, ACCURACY_TRUTH), rng)
    q = random_pose_set(robot, VOLUME, 200, ORIENT, rng).q
    data = simulate(robot, q, truth, rng, SimOptions(noise=SIGMA, dropout=0.0)).data

    def start():
        m = FlexibleModel(robot, "seed")
        register(m, data)
        return m

    def ours():
        m = start()
        t0, c0 = time.perf_counter(), time.process_time()
        r = solve(m, data, SolveOptions(robust=False))
        return time.perf_counter() - t0, time.process_time() - c0, m, r

    ours()  # warm-up (imports, caches)
    runs = [ours() for _ in range(10)]
    t_ours, c_ours, m1, r1 = min(runs, key=lambda t: t[0])
    c_ours = min(t[1] for t in runs)
    m2 = start()
    # the same active set as ours after identifiability, so both solve the same problem
    m2.registry.active[:] = m1.registry.active
    x0 = m2.registry.get_active()
    vals = m2.registry.values.copy()
    act = m2.registry.active

    def fun(x):
        v = vals.copy()
        v[act] = x
        return residuals(m2, data, values=v, jacobian=False).r

    t_ref = c_ref = np.inf
    for _ in range(10):  # as many runs as ours: the best of each is as likely to have found a quiet moment
        t0, c0 = time.perf_counter(), time.process_time()
        sol = scipy.optimize.least_squares(fun, x0, jac="2-point", method="trf", x_scale="jac")
        t_ref, c_ref = min(t_ref, time.perf_counter() - t0), min(c_ref, time.process_time() - c0)
    rms_ref = float(np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 3) ** 2, axis=1))))
    m3 = start()
    from kinematics.identifiability import analyse, analyse_qr
    J0 = residuals(m3, data).J
    assert J0 is not None
    t_id = t_qr = np.inf
    for _ in range(5):  # the analysis as solve runs it (from the normal matrix, JᵀJ included), and by QR
        t0 = time.perf_counter()
        analyse(J0, m3.registry.names, gram=J0.T @ J0)
        t1 = time.perf_counter()
        analyse_qr(J0, m3.registry.names)
        t_id, t_qr = min(t_id, t1 - t0), min(t_qr, time.perf_counter() - t1)
    t_ev = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        residuals(m3, data)
        t_ev = min(t_ev, time.perf_counter() - t0)
    print(f"{int(act.sum())} parameters fitted of {len(m3.registry)}, {data.n_obs} readings")
    print(f"ours: {t_ours * 1e3:.1f} ms, CPU {c_ours * 1e3:.1f} ms ({r1.iterations} iterations, {r1.evaluations} "
          f"evaluations, {r1.passes} pass(es), RMS {r1.rms * 1e3:.4f} mm; one residual + Jacobian evaluation "
          f"{t_ev * 1e3:.1f} ms, identifiability {t_id * 1e3:.1f} ms with JᵀJ, by QR {t_qr * 1e3:.1f} ms)")
    print(f"scipy least_squares 2-point: {t_ref * 1e3:.0f} ms, CPU {c_ref * 1e3:.0f} ms ({sol.nfev} iterations of "
          f"{int(act.sum()) + 1} residual evaluations, RMS {rms_ref * 1e3:.4f} mm)")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"speed ratio: {t_ref / t_ours:.1f}× (CPU time {c_ref / c_ours:.1f}×; aim ≥ 20×; load average {load:.1f} "
          f"on {os.cpu_count()} CPUs, best of 10 runs each)")
    benchjson.figure("speed: the seed solve", t_ours * 1e3, "ms")
    benchjson.figure("speed: scipy least_squares 2-point FD", t_ref * 1e3, "ms")
    benchjson.figure("speed: ratio (wall)", round(t_ref / t_ours, 2), "×", "≥ 20×")


def _refits(base, data, cands: list[str], prior_deg: float | None = None, label: str = "") -> list[int]:
    """Iterations of each refit: the converged ``base`` with one candidate added, solved as the diagnosis does
    (``prior_deg``: a prior of that σ [deg] on the candidate's angle parameters)."""
    its = []
    for c in cands:
        m = base.with_effects(c)
        if prior_deg is not None:
            reg = m.registry
            for i in range(len(reg)):
                p = reg.params[i]
                if p.name not in base.registry and p.unit == "deg":
                    reg.set_prior(p.name, np.radians(prior_deg))
        t0 = time.perf_counter()
        r = solve(m, data, SolveOptions())
        its.append(r.iterations)
        print(f"  {c:<44}{r.iterations:>4} iterations{'' if r.converged else ' (not converged)'}"
              f"{(time.perf_counter() - t0) * 1e3:>8.0f} ms")
    a = np.array(its)
    print(f"  iterations per refit: mean {a.mean():.1f}, median {np.median(a):.0f}, max {a.max()} over {len(a)} "
          f"(aim ≤ 8)")
    benchjson.figure(f"refit, {label}: mean iterations over {len(a)}", round(float(a.mean()), 2), "", "≤ 8")
    return its


def bench_refit(robot, quick: bool) -> None:
    from pathlib import Path

    from kinematics.measurements import read_measurements
    print("== refit: iterations per refit of a converged model with one candidate effect (as the diagnosis)")
    rng = np.random.default_rng(17)
    truth = draw_truth(robot, effects_for(robot, "rigid+joint_compliance@q2"), rng)
    q = random_pose_set(robot, VOLUME, 200, ORIENT, rng).q
    data = simulate(robot, q, truth, rng, SimOptions(noise=SIGMA, dropout=0.0)).data
    cal = calibrate(FlexibleModel(robot, "rigid"), data, None)
    print(f"simulated kr360-rail, truth rigid + joint_compliance@q2, 200 poses: rigid calibration "
          f"{cal.result.iterations} iterations")
    joints = ["q2", "q3"] if quick else ["q1", "q2", "q3", "q5"]
    cands = ([f"joint_compliance@{j}" for j in joints] + [f"encoder_eccentricity@{j}" for j in joints]
             + [f"joint_error_map@{j}" for j in joints] + [f"joint_harmonic@{j}(orders=2,3)" for j in joints[:2]])
    _refits(cal.model, data, cands, label="simulated kr360-rail")
    path = Path(__file__).resolve().parents[2] / "shared" / "data" / "ur10-ipa" / "series_C.csv"
    if quick or not path.is_file():
        print("UR10: skipped" + ("" if quick else f" ({path} is not present)"))
        return
    ur = load_robot("ur10-tmac")
    full = read_measurements(path, ur)
    idx = np.random.default_rng(0).permutation(full.n_poses)
    train = full.subset(np.sort(idx[:full.n_poses // 2]))
    t0 = time.perf_counter()
    cal = calibrate(FlexibleModel(ur, "rigid"), train, None)
    print(f"UR10 series C, {train.n_poses} training poses (seeded half): rigid calibration {cal.result.iterations} "
          f"iterations, {time.perf_counter() - t0:.1f} s")
    joints = [j.name for j in ur.joints]
    cands = ([f"joint_error_map@{j}" for j in joints] + [f"encoder_eccentricity@{j}" for j in joints]
             + [f"joint_harmonic@{j}(orders=2,3)" for j in joints] + [f"joint_compliance@{j}" for j in joints[1:4]])
    _refits(cal.model, train, cands, label="UR10 series C")
    from kinematics.diagnosis.fit import hold_near_dependent

    held, names = hold_near_dependent(cal.model, train, 1e-5)
    print(f"the same refits as the diagnosis runs them, its near-dependent parameters held ({', '.join(names)}):")
    _refits(held, train, cands, label="UR10, near-dependent held")
    print("the same refits with a 0.05° prior on the candidate's angle parameters (what a physical prior does to "
          "directions the data hardly see):")
    _refits(cal.model, train, cands, prior_deg=0.05, label="UR10, 0.05° prior on the candidate")
    base = FlexibleModel(ur, "rigid")
    for p in base.registry.params:
        if p.effect in ("link_geometry", "joint_offset", "smr_offset"):
            base.registry.set_prior(p.name, np.radians(1.0) if p.unit == "deg" else 1e-3)
    cal = calibrate(base, train, None)
    print(f"weak physical priors on the rigid geometry too (1° and 1 mm): rigid calibration {cal.result.iterations} "
          f"iterations, RMS {cal.result.rms * 1e3:.4f} mm, {len(cal.result.fixed)} parameters fixed; refits:")
    _refits(cal.model, train, cands, prior_deg=0.05, label="UR10, weak priors on the geometry too")


def _ik_batch(truth, T, seed, threads: int, reps: int = 3):
    """compensated_ik of the batch ``reps`` times on ``threads`` kernel threads: (result, best wall, best CPU) [s]."""
    from kinematics.tape import parallel_kernels

    walls, cpus = [], []
    with parallel_kernels(threads):
        compensated_ik(truth, T[:300], seed[:300], ["e1"])  # the parallel kernels loaded too
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            res = compensated_ik(truth, T, seed, ["e1"])
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
    return res, min(walls), min(cpus)


def bench_ik(robot, n: int) -> None:
    import pinocchio as pin

    from kinematics.compensate import tcp_error

    print(f"== compensated IK: {n} targets across the volume, seed-calibrated robot, tolerance 0.1 µm / 0.1 µrad")
    rng = np.random.default_rng(11)
    truth = draw_truth(robot, effects_for(robot, "seed"), rng)
    ps = random_pose_set(robot, VOLUME, n, ORIENT, rng)
    nom = FlexibleModel(robot, []).predict(ps.q, frame="world")
    T = make_T(nom.R_tcp, nom.points[:, -1])
    seed = ps.q * np.eye(robot.dof)[0]  # the rail position given, nothing else
    compensated_ik(truth, T[:20], seed[:20], ["e1"])  # compiled code loaded (numba's disk cache) before timing
    print(f"  load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; best of 3 runs each")
    res, dt, dc = _ik_batch(truth, T, seed, 1)
    ok = res.reached
    e, _ = tcp_error(truth, res.q, T)  # independent check of the returned joints
    print(f"batch (closed-form nominal IK on the nearest branch, then Newton on the calibrated model), one thread: "
          f"{n / dt:,.0f} poses/s, {ok.mean() * 100:.2f} % within tolerance and limits, max error "
          f"{np.linalg.norm(e[ok, :3], axis=1).max() * 1e6:.4f} µm / {np.linalg.norm(e[ok, 3:], axis=1).max() * 1e6:.4f}"
          f" µrad; {res.evaluations} batched model evaluations (aim ≥ 100 000 poses/s); CPU {dc * 1e3:.0f} ms "
          f"({n / dc:,.0f} poses/s of CPU time)")
    benchjson.figure(f"compensated IK: {n} targets, one thread", round(n / dt), "poses/s", "≥ 100 000 poses/s")
    res2, dt2, dc2 = _ik_batch(truth, T, seed, 2)
    same = np.array_equal(res2.q, res.q)
    print(f"  the same batch with the pose-parallel kernels on 2 of numba's threads (parallel_kernels(2); the "
          f"product's default is one): {n / dt2:,.0f} poses/s wall, CPU {dc2 * 1e3:.0f} ms over both threads; "
          f"{'the same joints bit for bit' if same else 'DIFFERENT joints'}")
    t0 = time.perf_counter()
    truth.predict(ps.q, frame="world", joint_jacobian=True)
    t_eval = time.perf_counter() - t0
    print(f"  one batched evaluation of the calibrated model with its joint Jacobian: {t_eval * 1e3:.1f} ms "
          f"({n / t_eval:,.0f} poses/s): the IK batch is {dt / t_eval:.1f} evaluations' worth")
    lat, cpu, evals = [], [], []
    for k in range(50):
        t0, c0 = time.perf_counter(), time.process_time()
        r1 = compensated_ik(truth, T[k:k + 1], ps.q[k:k + 1], ["e1"])
        lat.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        evals.append(r1.evaluations)
    t1 = []
    for k in range(50):
        t0 = time.perf_counter()
        truth.predict(ps.q[k:k + 1], frame="world", joint_jacobian=True)
        t1.append(time.perf_counter() - t0)
    m = pin.buildModelFromUrdf(robot.urdf_path)
    d = m.createData()
    t0 = time.perf_counter()
    for k in range(2000):
        pin.forwardKinematics(m, d, ps.q[k % n])
    fk = (time.perf_counter() - t0) / 2000
    print(f"single call: {np.median(lat) * 1e3:.2f} ms median, {np.min(lat) * 1e3:.2f} ms best of 50 (a loaded "
          f"machine preempts a call now and then), CPU {np.median(cpu) * 1e3:.2f} ms median / "
          f"{np.min(cpu) * 1e3:.2f} ms best; {np.mean(evals):.1f} model evaluations a call, one evaluation of "
          f"one pose {np.median(t1) * 1e3:.2f} ms median; aim ≤ 1 ms); one nominal pinocchio FK call: {fk * 1e6:.1f} µs")
    benchjson.figure("compensated IK: single call, median", np.median(lat) * 1e3, "ms", "≤ 1 ms")
    _ik_first_call(robot, truth, T, ps.q)


def _ik_first_call(robot, truth, T, q) -> None:
    """The first call on a model just loaded from PARAMS.json (it records the chain's recipe then)."""
    import tempfile
    from pathlib import Path

    from kinematics.params_io import load_params, save_params

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "params.json"
        save_params(truth, path)
        first = []
        for k in range(20):
            m, _ = load_params(path, robot)
            t0 = time.perf_counter()
            compensated_ik(m, T[k:k + 1], q[k:k + 1], ["e1"])
            first.append(time.perf_counter() - t0)
    print(f"  the first call on a model just loaded from PARAMS.json (it records the chain's recipe): "
          f"{np.median(first) * 1e3:.2f} ms median of 20 loads")


def main(argv: list[str] | None = None) -> None:
    limit_blas_threads()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--only", default="accuracy,poses,ratio,speed,refit,ik")
    ap.add_argument("--draws", type=int, default=10, help="draws of the design ratio (default 10)")
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "calibration", argv) as rec:
        _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> None:
    robot = load_robot("kr360-rail")
    parts = args.only.split(",")
    if "accuracy" in parts:
        bench_accuracy(robot, 1 if args.quick else 3)
    if "poses" in parts:
        bench_poses(robot, [30, 60] if args.quick else [30, 50, 70, 100, 150, 200], 1 if args.quick else 2)
    if "ratio" in parts:
        bench_design_ratio(robot, 2 if args.quick else args.draws)
    if "speed" in parts:
        bench_speed(robot)
    if "refit" in parts:
        bench_refit(robot, args.quick)
    if "ik" in parts:
        bench_ik(robot, 300 if args.quick else 10000)


if __name__ == "__main__":
    main()
