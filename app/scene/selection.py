"""A click near a pose (a reading's point or a pose-set ghost) selects it: the robot goes to that pose, a marker
shows it, and ``state()`` reports it with a counter the page polls."""

from __future__ import annotations

import numpy as np

from kinematics.transforms import Array

from .readings import Readings

PICK_ANGLE = np.radians(2.0)
"""A click selects the pose nearest to its ray within this angle [rad]."""


def pick(points: Array, origin: Array, direction: Array, max_angle: float = PICK_ANGLE) -> int | None:
    """Index of the point (N, 3) nearest to a click ray in angle, if within ``max_angle`` [rad] and in front."""
    p = np.asarray(points, dtype=float) - np.asarray(origin, dtype=float)
    if not len(p):
        return None
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    dist = np.linalg.norm(p, axis=1)
    cos = (p @ d) / np.maximum(dist, 1e-12)
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    k = int(np.argmin(ang))
    return k if ang[k] <= max_angle else None


class Selection(Readings):
    """Picking and selecting poses; the state the page polls."""

    def _clicked(self, event) -> None:
        self.select_by_ray(np.array(event.ray_origin), np.array(event.ray_direction))

    def select_by_ray(self, origin: Array, direction: Array) -> dict | None:
        """Select the pose nearest to a click ray: a reading of the error vectors if shown, else a ghost."""
        with self.lock:
            cands: list[tuple[str, Array, list[str]]] = []
            if self.errors and self.show["vectors"].value:
                cands.append(("reading", np.asarray(self.errors["world_mm"], dtype=float) / 1000.0,
                              list(self.errors["pose"])))
            if self.poses is not None and self.show["ghosts"].value:
                cands.append(("poseset", self.ghost_points, self.poses[0]))
            for source, pts, ids in cands:
                k = pick(pts, origin, direction)
                if k is not None:
                    return self.select(ids[k], source, k)
            return None

    def select(self, pose: str, source: str, index: int) -> dict:
        """Select a pose (by id): the robot goes there, it is highlighted, ``state()`` reports it."""
        with self.lock:
            if source == "reading" and self.errors:
                j = self.errors["pose"].index(pose)
                self.set_joints(dict(zip(self.errors["joints"], self.errors["q"][j], strict=True)))
                at = np.asarray(self.errors["world_mm"][index], dtype=float) / 1000.0
            elif self.poses is not None:
                self._set_q(self.poses[1][index])
                at = self.ghost_points[index]
            else:
                raise ValueError("nothing to select: no pose set or error vectors shown")
            self.selections += 1
            self.selected = {"pose": pose, "source": source, "index": int(index), "seq": self.selections}
            self.target.scene.add_icosphere("/selected", radius=0.03 * max(self.diagonal, 1.0), color=(255, 0, 255),
                                            opacity=0.3, position=tuple(at))
            self.target.scene.add_label("/selected/label", f"pose {pose}", position=(0.0, 0.0, 0.0))
            return dict(self.selected)

    def state(self) -> dict:
        """What the scene shows, for the page to poll (no side effects): robot, selected pose (with a counter that
        grows on every click), layers, error-vector scale and legend, camera framing."""
        with self.lock:
            return {"robot": self.robot.name,
                    "selected": dict(self.selected) if self.selected else None,
                    "layers": {k: bool(cb.value) for k, cb in self.show.items()},
                    "vectors": dict(self.vectors) if self.vectors else None,
                    "sigma": dict(self.sigma_shown) if self.sigma_shown else None,
                    "envelope": None if self.envelope is None else
                    {"tcp_box_mm": self.envelope.get("tcp_box_mm"),
                     "sliders": [sl.label for sl in self.sliders]},
                    "framing": {"lo": self.box[0].tolist(), "hi": self.box[1].tolist(),
                                "camera": self.camera[0].tolist(), "look_at": self.camera[1].tolist()}}
