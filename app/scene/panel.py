"""The GUI panel (small, floating, collapsed): which layers are shown, the error vectors' length and model, and
the colour legend in a panel of its own that stays on screen with the main panel closed."""

from __future__ import annotations

import functools

from .selection import Selection
from .vectors import VECTOR_FRACTION


class Panel(Selection):
    """The panel's controls."""

    def _build_panel(self) -> None:
        """The panel's folders and the legend panel (the joint sliders come with the robot)."""
        gui = self.target.gui
        gui.configure_theme(control_width="small", show_logo=False, show_share_button=False)
        with gui.add_folder("Show", order=1):
            self.show = {"ghosts": gui.add_checkbox("pose ghosts", True), "vectors": gui.add_checkbox("error vectors",
                                                                                                      True),
                         "volume": gui.add_checkbox("working volume", True)}
            for layer, cb in self.show.items():
                cb.on_update(functools.partial(self._layer_toggled, layer))
        with gui.add_folder("Error vectors", order=2):
            self.length = gui.add_slider("95th pct length [%]", 1.0, 20.0, 0.5, 100 * VECTOR_FRACTION)
            self.length.on_update(lambda _e: self._draw_errors())
            self.which = gui.add_dropdown("model", ("calibrated", "nominal"), initial_value="calibrated")
            self.which.on_update(lambda _e: self._draw_errors())
            self.mag_text = gui.add_markdown("no error vectors shown")
        panel = gui.main_panel  # small and collapsed: the scene gets the frame, the panel opens on demand
        panel.float(x=-8, y=8, width=260)
        panel.minimize()
        self.legend_panel = gui.add_panel(visible=False)  # the colour legend stays on screen with the panel closed
        with self.legend_panel.add_tab("Error vectors"):
            self.legend_html = gui.add_html("")
        self.legend_panel.float(x=8, y=-8, width=220)
