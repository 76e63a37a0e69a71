"""Repeated configurations and copied readings in a measurement file (issue 22 #8): a file made of copies of one
file under new pose ids calibrated without a word, and its held-out figure looked like one of new poses. The
training/held-out split and the cross-validation folds keep the visits of a configuration on one side
(:func:`kinematics.calibrate.split_holdout`, :func:`kinematics.crossval.pose_folds`); this says how many there are."""

from __future__ import annotations

import numpy as np

from .breakdown import repeat_groups
from .measurements import Dataset


def copies_warnings(data: Dataset, name: str) -> list[str]:
    """Warnings for ``data`` read from ``name``: poses whose joint values *and* readings repeat an earlier pose's
    exactly (copies under new pose ids), and, without copies, a file whose poses are mostly revisits of other
    poses' configurations (joint values within 0.05°). A few designed revisits (ISO 9283) say nothing."""
    n = data.n_poses
    if n < 2:
        return []
    groups = repeat_groups(data, np.ones(data.q.shape[1], dtype=bool))
    configs = len(np.unique(groups))
    order = np.lexsort((data.obs_target, data.obs_pose))
    nm = np.round(data.xyz[order] * 1e9).astype(np.int64)  # readings to the nanometre
    rows = np.column_stack([data.obs_target[order], nm])
    start = np.searchsorted(data.obs_pose[order], np.arange(n + 1))
    seen: dict[bytes, int] = {}
    copies, readings, example = 0, 0, None
    for p in range(n):
        block = rows[start[p]:start[p + 1]]
        if not len(block):
            continue
        key = np.round(data.q[p], 9).tobytes() + block.tobytes()
        first = seen.setdefault(key, p)
        if first != p:
            copies += 1
            readings += len(block)
            example = example or (data.pose_ids[p], data.pose_ids[first])
    if copies and example:
        return [f"{name}: {copies} of its {n} poses repeat an earlier pose's joint values and readings exactly "
                f"({readings} identical readings; e.g. pose {example[0]!r} is a copy of {example[1]!r}): copies "
                f"of the same measurement under new pose ids, not new measurements ({configs} distinct "
                "configurations); each configuration's copies are kept on one side of the training/held-out "
                "split"]
    revisits = n - configs
    if revisits > n // 2:
        return [f"{name}: {revisits} of its {n} poses revisit another pose's configuration (joint values within "
                f"0.05°): {configs} distinct configurations; each configuration's visits are kept on one side of "
                "the training/held-out split"]
    return []
