"""What the scene keeps, declared once for the parts of ``Scene`` that share it (``layers``, ``robot_view``,
``readings``, ``selection``, ``panel``; ``view.Scene`` puts them together and sets it)."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

from kinematics.robot import Robot
from kinematics.transforms import Array

if TYPE_CHECKING:
    import viser


class SceneState:
    """The viser server, where it is drawn, the lock every change takes, and what is shown (set in
    ``SceneView.__init__``)."""

    server: viser.ViserServer
    target: viser.ViserServer | viser.ClientHandle
    """Where it is drawn (its ``scene`` and ``gui``): the server (every client sees it) or one client (only that
    browser tab sees it)."""
    lock: threading.RLock
    robot: Robot
    errors: dict | None
    """The residuals whose error vectors are drawn (``show_errors``), or none."""
    error_pose: str | None
    poses: tuple[list[str], Array] | None
    """The pose set shown as ghosts: its ids and joint values (P, dof) [rad, m]."""
    selected: dict | None
    selections: int
    vectors: dict | None
    """Scale, counts and legend of the drawn error vectors (``state()["vectors"]``)."""
    sigma_shown: dict | None
    """The σ bands [mm] and how many compensated targets are drawn in each colour (``show_sigma``), or none."""
    envelope: dict | None
    """The open calibration's envelope drawn (its TCP box, the sliders' marks), or none."""
    handles: list
    layer_handles: dict[str, list]
    folder: object | None
    show: dict[str, viser.GuiCheckboxHandle]
    length: viser.GuiSliderHandle[float]
    which: viser.GuiDropdownHandle[str]
    mag_text: viser.GuiMarkdownHandle
    legend_panel: viser.PanelHandle
    legend_html: viser.GuiHtmlHandle
