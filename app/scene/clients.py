"""Browser tabs and their viser clients (issue 22 #4). Each tab of the page names itself with a tab id of its own
(``static/app.js``): its scene frame's websocket carries it (``/scene?tab=ID``), the relay hands it to viser's port
in :data:`TAB_HEADER`, and the tab's ``/api/scene/*`` requests carry it (``?client=ID``). While viser's handler
runs for that connection, :data:`CONNECTING_TAB` holds it, so the scene's connect callback learns which tab a new
viser client belongs to. A tab id is only ever a key of the scene's own map (never a path, a name or code)."""

from __future__ import annotations

import re
import threading
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import Any

TAB_HEADER = "X-Cockpit-Tab"
"""The header with the tab id that the relay adds to the websocket it opens to viser's port."""
TAB_PATTERN = r"^[A-Za-z0-9_-]{6,64}$"
"""A tab id: 6 to 64 letters, digits, ``-`` or ``_``."""
CONNECTING_TAB: ContextVar[str | None] = ContextVar("cockpit_connecting_tab", default=None)
"""The tab id of the websocket whose viser handler is running (none: a client that named no tab)."""
WAIT_S = 10.0
"""How long a request for a connected tab waits for its scene to be built [s]."""


def tab_id(value: str | None) -> str | None:
    """``value`` if it is a tab id (:data:`TAB_PATTERN`), else none."""
    return value if value is not None and re.fullmatch(TAB_PATTERN, value) else None


@dataclass
class TabScene:
    """One tab's viser client and the scene drawn for it (built in the background once the client connects)."""

    client_id: int
    ready: threading.Event = field(default_factory=threading.Event)
    view: Any = None
    """The tab's ``SceneView`` once built."""
    error: str | None = None
    """Why it could not be built, if so."""
