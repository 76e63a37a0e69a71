"""The layers (pose ghosts, error vectors, working volume): shown or hidden with the panel's checkboxes, their
nodes kept per layer; the colour legend follows the vectors layer."""

from __future__ import annotations

import numpy as np

from kinematics.transforms import Array

from .state import SceneState
from .vectors import legend_markup


class Layers(SceneState):
    """Showing and hiding the layers, and drawing into them."""

    def set_layers(self, **shown: bool) -> None:
        """Show or hide ``ghosts``, ``vectors``, ``volume`` (the panel's checkboxes follow)."""
        for layer, on in shown.items():
            if layer not in self.show:
                raise ValueError(f"no layer {layer!r}: layers are {', '.join(self.show)}")
            self.show[layer].value = bool(on)  # type: ignore[misc]
            self._apply_layer(layer)

    def _layer_toggled(self, layer: str, _event: object) -> None:
        self._apply_layer(layer)

    def _apply_layer(self, layer: str) -> None:
        with self.lock:
            for h in self.layer_handles[layer]:
                h.visible = bool(self.show[layer].value)
            if layer == "vectors":
                self._update_legend()

    def _layer(self, layer: str, handle) -> None:
        handle.visible = bool(self.show[layer].value)
        self.layer_handles[layer] = [h for h in self.layer_handles[layer] if h.name != handle.name] + [handle]

    def _cloud(self, layer: str, name: str, points: Array, rgb: tuple[int, int, int], size: float) -> None:
        """A point cloud of a layer, redrawn in place when it exists (a re-added node can lag in the browser)."""
        colors = np.tile(np.array(rgb, dtype=np.uint8), (len(points), 1))
        old = next((h for h in self.layer_handles[layer] if h.name == name), None)
        if old is not None:
            old.points, old.colors = np.asarray(points, dtype=np.float32), colors
        else:
            self._layer(layer, self.target.scene.add_point_cloud(name, np.asarray(points), colors=colors,
                                                                 point_size=size, point_shape="circle"))

    def _update_legend(self) -> None:
        v = self.vectors
        self.legend_panel.visible = bool(v) and bool(self.show["vectors"].value)
        if not v:
            self.legend_html.content = ""
            return
        self.legend_html.content = legend_markup(v)
