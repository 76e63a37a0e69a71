"""The 3D scene (viser, its own port): the robot drawn from its URDF, the tracker, the working volume, pose-set
ghosts, live readings and error vectors scaled to a readable length, with a colour legend in mm.

- Meshes: a URDF ``<mesh filename="package://PKG/REL">`` is read from inside the example-robot-data package only
  (``resolve_mesh``; anything else is refused and the link falls back to primitives). Box visuals (the KR360's)
  become capsules and cylinders (``box_primitives``); links without a visual get nothing but the skeleton line.
- Camera: ``framing_box`` bounds the robot's reachable space (base, joint origins and TCP over poses drawn
  within the joint limits); ``camera_for_box`` places the camera so that box fills the view. It reframes on
  every robot change.
- Error vectors: the 95th-percentile error is drawn ``VECTOR_FRACTION`` of the framing box's diagonal long
  (``vector_magnification``); colours run from green (0) to red (the 95th percentile and beyond), legend in mm.
- A click near a pose (a reading's point or a pose-set ghost) selects it: ``Scene.state()`` reports it with a
  counter the page polls, and the robot moves to that pose.

Frames: everything in the world frame [m]; ``T_world_link = T_world_base · T_base_link(q)`` from pinocchio's
kinematics of the whole URDF tree (fixed links included), the chain's joints set, the others at zero.

Parts: ``shapes`` (link shapes from the URDF), ``framing`` (camera and boxes), ``vectors`` (scale, colours,
legend), and the ``Scene`` put together in ``view`` from ``layers``, ``robot_view``, ``readings``, ``selection`` and
``panel`` (their shared state declared in ``state``).
"""

from __future__ import annotations

from .framing import box_edges, camera_basis, camera_for_box, framing_box, home_pose
from .robot_view import LinkKinematics
from .selection import PICK_ANGLE, pick
from .shapes import ROBOT_COLOR, MeshRefused, Visual, box_primitives, parse_visuals, resolve_mesh
from .shapes import link_geometry as link_geometry  # re-exported (not in __all__: an effect's name as a string)
from .vectors import LEGEND_STOPS, VECTOR_FRACTION, error_colors, legend, vector_magnification
from .view import Scene

__all__ = ["LEGEND_STOPS", "PICK_ANGLE", "ROBOT_COLOR", "VECTOR_FRACTION", "LinkKinematics", "MeshRefused", "Scene",
           "Visual", "box_edges", "box_primitives", "camera_basis", "camera_for_box", "error_colors", "framing_box",
           "home_pose", "legend", "parse_visuals", "pick", "resolve_mesh", "vector_magnification"]
