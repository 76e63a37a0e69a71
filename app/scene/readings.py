"""Pose-set ghosts (TCP and targets of each pose, the working volume), live readings, and the error vectors of a
fit's residuals scaled to a readable length, coloured, with their legend."""

from __future__ import annotations

import numpy as np

from kinematics.model import FlexibleModel
from kinematics.transforms import Array

from .framing import box_edges
from .robot_view import RobotView
from .vectors import error_colors, legend, sigma_colors, thinned, thinned_note, vector_magnification


class Readings(RobotView):
    """Pose sets, live readings and error vectors."""

    def show_poseset(self, q: Array, volume_mm: list[float] | None, ids: list[str] | None = None) -> None:
        """Ghosts (TCP and targets) of a pose set (P, dof) [rad, m] and its working volume [mm]."""
        with self.lock:
            s = self.target.scene
            pred = FlexibleModel(self.robot, []).predict(q, frame="world")
            self.poses = (list(ids) if ids is not None else [str(k + 1) for k in range(len(q))], np.asarray(q))
            self.ghost_points = pred.points[:, -1]
            r = 0.004 * max(self.diagonal, 1.0)
            self._cloud("ghosts", "/poses/tcp", pred.points[:, -1], (30, 144, 255), 2 * r)
            self._cloud("ghosts", "/poses/smr", pred.points[:, :-1].reshape(-1, 3), (220, 20, 60), r)
            for h in [h for h in self.layer_handles["volume"] if h.name == "/volume"]:
                h.remove()  # a pose set without a volume (an uploaded one) shows none
            self.layer_handles["volume"] = []
            if volume_mm:
                v = np.array(volume_mm, dtype=float) / 1000.0
                lo, hi = np.minimum(v[:3], v[3:]), np.maximum(v[:3], v[3:])
                self._layer("volume", s.add_line_segments("/volume", box_edges(lo, hi), colors=(0, 160, 0),
                                                          thickness=2.0, thickness_units="screen"))
            if len(q):
                self._set_q(q[0])

    def show_envelope(self, envelope: dict | None) -> None:
        """What the open calibration's training data cover (REPORT.json ``envelope``): its TCP box in orange in the
        volume layer, and on each joint slider's label the exercised range (with the number of gaps; the hint names
        every interval); none (an older calibration): both cleared."""
        with self.lock:
            for h in [h for h in self.layer_handles["volume"] if h.name == "/envelope"]:
                h.remove()
            self.layer_handles["volume"] = [h for h in self.layer_handles["volume"] if h.name != "/envelope"]
            self.envelope = envelope
            box = (envelope or {}).get("tcp_box_mm")
            if box:
                lo, hi = np.asarray(box[0], dtype=float) / 1000.0, np.asarray(box[1], dtype=float) / 1000.0
                self._layer("volume", self.target.scene.add_line_segments(
                    "/envelope", box_edges(lo, hi), colors=(255, 140, 0), thickness=2.0, thickness_units="screen"))
            joints = (envelope or {}).get("joints", {})
            for jt, sl in zip(self.robot.joints, self.sliders, strict=True):
                ivs = (joints.get(jt.name) or {}).get("intervals") or []
                gaps = f", {len(ivs) - 1} gap{'s' if len(ivs) > 2 else ''}" if len(ivs) > 1 else ""
                sl.label = f"{jt.name} [{jt.unit}]" + (f" · calibrated {ivs[0][0]:.0f}…{ivs[-1][1]:.0f}{gaps}"
                                                       if ivs else "")
                sl.hint = f"calibrated over {'; '.join(f'{a:.0f}…{b:.0f}' for a, b in ivs)} {jt.unit}" if ivs else None

    def show_sigma(self, points: Array, sigma_mm: Array, bands_mm: list[float]) -> None:
        """Compensated targets' TCPs (N, 3) [m, world] coloured by their σ [mm] (``vectors.sigma_colors``), in the
        vectors layer; ``sigma_shown`` in ``state()`` counts each colour."""
        with self.lock:
            colors = sigma_colors(sigma_mm, bands_mm)
            for h in [h for h in self.layer_handles["vectors"] if h.name == "/sigma"]:
                h.remove()
            self.layer_handles["vectors"] = [h for h in self.layer_handles["vectors"] if h.name != "/sigma"]
            if len(points):
                self._layer("vectors", self.target.scene.add_point_cloud(
                    "/sigma", np.asarray(points, dtype=np.float32), colors=colors,
                    point_size=0.012 * max(self.diagonal, 1.0), point_shape="circle"))
            band = np.minimum(np.searchsorted(np.asarray(bands_mm, dtype=float), np.asarray(sigma_mm, dtype=float)), 2)
            self.sigma_shown = {"bands_mm": list(bands_mm), "counts": [int(np.sum(band == b)) for b in range(3)]}

    def show_live(self, points_mm: list[list[float]]) -> None:
        """Live readings (tracker frame, mm) shown in the world through the cell's tracker placement."""
        if not points_mm:
            return
        T = self.robot.T_world_tracker
        p = np.asarray(points_mm, dtype=float) / 1000.0 @ T[:3, :3].T + T[:3, 3]
        with self.lock:
            self.target.scene.add_point_cloud("/live", p, colors=(255, 215, 0), point_size=0.004 * self.diagonal,
                                              point_shape="circle")

    def clear_errors(self) -> None:
        """Take the error vectors (and their legend) out of the scene: a failed fit, or none open."""
        with self.lock:
            for h in self.layer_handles["vectors"]:
                h.remove()
            self.layer_handles["vectors"].clear()
            self.errors, self.error_pose, self.vectors, self.sigma_shown = None, None, None, None
            self.mag_text.content = "no error vectors shown"
            self._update_legend()

    def show_errors(self, residuals: dict, pose: str | None = None) -> None:
        """Error vectors of every reading, or of one pose (the robot is then put in that pose)."""
        with self.lock:
            self.errors = residuals
            self.error_pose = pose
            if pose is not None:
                k = residuals["pose"].index(pose)
                self.set_joints(dict(zip(residuals["joints"], residuals["q"][k], strict=True)))
            self._draw_errors()

    def _draw_errors(self) -> None:
        with self.lock:
            if not self.errors:
                return
            key = "calibrated_mm" if self.which.value == "calibrated" else "nominal_mm"
            sel = np.array([self.error_pose is None or p == self.error_pose for p in self.errors["pose"]])
            p = np.asarray(self.errors["world_mm"], dtype=float)[sel] / 1000.0
            e = np.asarray(self.errors[key], dtype=float)[sel] / 1000.0
            norm = np.linalg.norm(e, axis=1)
            mag = vector_magnification(norm, self.diagonal, float(self.length.value) / 100.0)
            p95 = float(np.percentile(norm, 95)) if len(norm) else 0.0
            keep = thinned(len(norm))  # 14,946 arrows froze the browser: at most MAX_VECTORS, the scale from all
            self.vectors = {"model": self.which.value, "magnification": mag, "p95_mm": p95 * 1e3,
                            "max_mm": float(norm.max(initial=0.0)) * 1e3, "count": int(len(norm)),
                            "shown": int(len(keep)), "legend": legend(p95 * 1e3)}
            p, e, norm = p[keep], e[keep], norm[keep]
            colors = error_colors(norm, p95)
            s = self.target.scene
            tip = p + e * mag
            w = 0.0015 * max(self.diagonal, 1.0)
            seg = np.stack([p, tip], axis=1).astype(np.float32)
            shown = {h.name: h for h in self.layer_handles["vectors"]}
            if "/errors/vectors" in shown and "/errors/at" in shown:  # redraw in place (a re-added node can lag)
                shown["/errors/vectors"].points, shown["/errors/vectors"].colors = seg, colors
                shown["/errors/at"].points, shown["/errors/at"].colors = p.astype(np.float32), colors
            else:
                self._layer("vectors", s.add_arrows("/errors/vectors", seg, colors=colors, shaft_radius=w,
                                                    head_radius=2.5 * w, head_length=6 * w))
                self._layer("vectors", s.add_point_cloud("/errors/at", p, colors=colors, point_size=3 * w,
                                                         point_shape="circle"))
            v = self.vectors
            self.mag_text.content = (f"{v['count']} readings, {self.which.value} model: 95th percentile "
                                     f"{p95 * 1e3:.3f} mm drawn ×{mag:.0f}" + thinned_note(v))
            self._update_legend()
