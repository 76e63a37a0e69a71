"""Model benchmark: one residual + Jacobian evaluation of 200 poses × 3 SMRs, batched vs a per-pose loop.

Prints the time of one evaluation with the ``seed`` and ``full`` specs on the default robot, and the same
computed with a naive Python loop over poses (one pose per model call). Aim: ≤ 20 ms for ``seed``.

Then the two parts of it: building the chain's tape for the poses (the effects emit their factors; once per
set of poses) and evaluating the kept tape with new parameter values (what a solver's every iteration costs).
Aim (issue 8): one ``seed`` evaluation ≤ 1 ms, ``full`` ≤ 3 ms.

    python bench/model.py
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from kinematics.measurements import Dataset
from kinematics.model import FlexibleModel
from kinematics.residuals import residuals
from kinematics.robot import load_robot
from kinematics.simulate import SimOptions, draw_truth, effects_for, random_poses, simulate
from kinematics.threads import limit_blas_threads

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def per_pose_loop(model: FlexibleModel, data: Dataset) -> None:
    for k in range(data.n_poses):
        sel = data.obs_pose == k
        one = model.predict(data.q[k:k + 1], data.context(np.array([k])), jacobian=True)
        assert one.J is not None
        _ = one.points[0, data.obs_target[sel]] - data.xyz[sel]
        _ = one.J[0, data.obs_target[sel]]


def check_loop_agrees(model: FlexibleModel, data: Dataset, J: np.ndarray) -> None:
    """The batched Jacobian equals the per-pose one (the two timings compute the same thing)."""
    one = model.predict(data.q[:1], data.context(np.array([0])), jacobian=True)
    assert one.J is not None
    rows = J[: 3 * int(np.sum(data.obs_pose == 0))].reshape(-1, 3, J.shape[1])
    assert np.allclose(rows, one.J[0, data.obs_target[data.obs_pose == 0]], atol=1e-12)


def m_dep(model: FlexibleModel, data: Dataset) -> np.ndarray:
    """Parameters the tape of ``data``'s poses was built with (payload × compliance)."""
    from kinematics.chain import build

    return build(model, data.q, data.context(), model.registry.values, "tracker").depends


def main(argv: list[str] | None = None) -> None:
    limit_blas_threads()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=15, help="timing repeats (best of)")
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "model", argv) as rec:
        _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> None:
    robot = load_robot("kr360-rail")
    rng = np.random.default_rng(0)
    q = random_poses(robot, args.poses, rng)
    truth = draw_truth(robot, effects_for(robot, "seed"), rng)
    data = simulate(robot, q, truth, rng, SimOptions(dropout=0.0, noise=15e-6)).data
    # All three SMRs in every pose (occlusion off) so the figure is 200 × 3 observations.
    full = np.repeat(np.arange(data.n_poses), 3)
    data = Dataset(data.robot, data.joint_names, data.pose_ids, data.q, data.target_names, full,
                   np.tile(np.arange(3), data.n_poses), np.zeros((len(full), 3)), data.time_s, data.temp_c)
    print(f"kr360-rail, {data.n_poses} poses × 3 SMRs = {data.n_obs} observations ({data.n_obs * 3} residuals)")
    print(f"{'spec':<6} {'params':>7} {'batched [ms]':>13} {'per-pose loop [ms]':>19} {'speed-up':>9}")
    for spec in ("seed", "full"):
        model = FlexibleModel(robot, spec)
        res = residuals(model, data)
        assert res.J is not None
        check_loop_agrees(model, data, res.J)
        def cold(m: FlexibleModel = model) -> None:
            m.clear_cache()  # a full evaluation: the gravity wrench of the poses is computed again
            residuals(m, data)

        t_b = best_of(cold, args.repeat)
        def loop(m: FlexibleModel = model) -> None:
            m.clear_cache()
            per_pose_loop(m, data)

        t_l = best_of(loop, max(1, args.repeat // 8))
        print(f"{spec:<6} {res.J.shape[1]:>7} {t_b * 1e3:>13.2f} {t_l * 1e3:>19.1f} {t_l / t_b:>8.0f}×")
        rec.figure(f"{spec}: batched evaluation", t_b * 1e3, "ms", "≤ 20 ms" if spec == "seed" else None)
        rec.figure(f"{spec}: per-pose loop", t_l * 1e3, "ms")
    print("aim: seed ≤ 20 ms")
    print(f"{'spec':<6} {'params':>7} {'build tape [ms]':>16} {'evaluate kept tape [ms]':>24} "
          f"{'+ residual rows [ms]':>21}")
    ctx = data.context()
    for spec in ("seed", "full"):
        model = FlexibleModel(robot, spec)
        residuals(model, data)  # compile / warm up
        x = model.registry.values.copy()
        step = np.full(len(x), 1e-9)
        step[m_dep(model, data)] = 0.0  # a payload × compliance product is linearised: changing it rebuilds

        def build(m: FlexibleModel = model) -> None:
            m.clear_cache()
            m.tape(data.q, ctx, m.registry.values)

        def warm(m: FlexibleModel = model, x0: np.ndarray = x, dx: np.ndarray = step) -> None:
            m.predict(data.q, ctx, values=x0 + dx, jacobian=True)  # new values, same poses: the tape is kept

        def rows(m: FlexibleModel = model, x0: np.ndarray = x, dx: np.ndarray = step) -> None:
            residuals(m, data, values=x0 + dx)  # and the (K·3, P) residual Jacobian the solver gets

        t_build, t_eval, t_rows = best_of(build, args.repeat), best_of(warm, args.repeat), best_of(rows, args.repeat)
        print(f"{spec:<6} {len(model.registry):>7} {t_build * 1e3:>16.2f} {t_eval * 1e3:>24.2f} {t_rows * 1e3:>21.2f}")
        rec.figure(f"{spec}: build tape", t_build * 1e3, "ms")
        rec.figure(f"{spec}: evaluate kept tape", t_eval * 1e3, "ms", "≤ 1 ms" if spec == "seed" else "≤ 3 ms")
        rec.figure(f"{spec}: + residual rows", t_rows * 1e3, "ms")
    print("aim: evaluation seed ≤ 1 ms, full ≤ 3 ms")


if __name__ == "__main__":
    main()
