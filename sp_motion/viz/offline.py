"""A meshcat window with no server: records commands and renders the same static HTML.

Exports from the CLI and CI need neither a subprocess nor free ports. Instead of copying the
server's logic, this drives meshcat's own ``ZMQWebSocketBridge.handle_zmq`` (scene tree,
object cache, ``get_scene`` HTML template) with its socket replaced by an in-memory reply, so
the file is byte-for-byte what ``Visualizer.static_html()`` returns from a real server.
"""

from __future__ import annotations

import meshcat
import numpy as np
import umsgpack
from meshcat.servers.tree import SceneTree
from meshcat.servers.zmqserver import ZMQWebSocketBridge

from ..errors import VisualizationError


class _Reply:
    """Stands in for the bridge's REP socket: keeps the last reply."""

    def __init__(self) -> None:
        self.last: bytes | None = None

    def send(self, data: bytes) -> None:
        self.last = data


class OfflineWindow:
    """Duck-types ``meshcat.visualizer.ViewerWindow``: ``send(command)``, ``get_scene()``."""

    zmq_url = None
    web_url = None
    server_proc = None

    def __init__(self) -> None:
        # The bridge's __init__ binds sockets and ports; only its state is needed here.
        bridge = ZMQWebSocketBridge.__new__(ZMQWebSocketBridge)
        bridge.tree = SceneTree()
        bridge.websocket_pool = set()
        bridge.web_url = "about:blank"
        bridge.zmq_socket = _Reply()
        self._bridge = bridge

    def _request(self, frames: list[bytes]) -> bytes:
        self._bridge.zmq_socket.last = None
        self._bridge.handle_zmq(frames)
        reply = self._bridge.zmq_socket.last
        if reply is None:
            raise VisualizationError(f"offline meshcat window: no reply to {frames[0]!r}")
        return reply

    def send(self, command) -> None:
        data = command.lower()
        reply = self._request([data["type"].encode("utf-8"), data["path"].encode("utf-8"),
                               umsgpack.packb(data)])
        if reply != b"ok":
            raise VisualizationError(f"offline meshcat window refused {data['type']}: {reply!r}")

    def get_scene(self) -> str:
        return self._request([b"get_scene"]).decode("utf-8")

    # --- inspection (tests, debugging): what a browser would be sent -------------------------
    def _node(self, path: str):
        node = self._bridge.tree
        for part in [p for p in path.split("/") if p]:
            if part not in node:
                raise KeyError(f"no meshcat node {path!r}")
            node = node[part]
        return node

    def transform(self, path: str) -> np.ndarray | None:
        """The 4×4 last set on node ``path`` (e.g. "/meshcat/robot"), or None."""
        data = self._node(path).transform
        if data is None:
            return None
        return np.asarray(umsgpack.unpackb(data)["matrix"], dtype=float).reshape(4, 4).T

    def object(self, path: str) -> dict | None:
        """The decoded ``set_object`` command of node ``path``, or None."""
        data = self._node(path).object
        return None if data is None else umsgpack.unpackb(data)

    def children(self, path: str) -> list[str]:
        """Names of the child nodes of ``path``."""
        return list(self._node(path).keys())

    def animation(self) -> dict | None:
        """The decoded last ``set_animation`` command, or None."""
        data = self._bridge.tree.animation
        return None if data is None else umsgpack.unpackb(data)

    def get_image(self):
        raise VisualizationError("an offline meshcat window has no browser to capture an image from")

    def wait(self) -> str:
        raise VisualizationError("an offline meshcat window has no browser to wait for")

    def open(self):
        raise VisualizationError("an offline meshcat window cannot be opened; export HTML instead")

    def __repr__(self) -> str:
        return "OfflineWindow()"


def offline_visualizer() -> meshcat.Visualizer:
    """A ``meshcat.Visualizer`` backed by an :class:`OfflineWindow` (no server, no ports)."""
    return meshcat.Visualizer(window=OfflineWindow())
