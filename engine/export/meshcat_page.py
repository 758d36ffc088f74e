"""One self-contained HTML page of a meshcat scene, built without meshcat's server.

meshcat's own ``Visualizer.static_html()`` asks its ZMQ/tornado server for the scene, which
means a server subprocess and a port per page. The page that server writes is simple: the
viewer bundle of the meshcat wheel (``meshcat/viewer/dist/main.min.js``, three.js and the
viewer, about 850 KB) inlined once, then every scene command as msgpack bytes handed to the
viewer's ``handle_command_bytearray``. :class:`MeshcatPage` builds the same page directly
from meshcat's command objects (``SetObject``, ``SetTransform``, ``SetProperty``,
``SetAnimation``): each command's ``lower()`` is packed with msgpack, exactly as the server
does, and carried in the page as base64 text, decoded in order by a few lines of script. No
server, no port, no network: the page opens from a file.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass, field
from functools import cache
from typing import Protocol

import umsgpack

from engine.export.meshcat_scene import PACKAGE_DIR, ScenePath, SetProperty
from engine.transforms import Array

#: Where the viewer bundle lies inside the meshcat package.
VIEWER_BUNDLE = ("viewer", "dist", "main.min.js")


class Command(Protocol):
    """A meshcat command (``meshcat.commands.SetObject`` and its siblings)."""

    def lower(self) -> dict[str, object]: ...


@cache
def viewer_bundle() -> str:
    """The text of ``main.min.js`` from the installed meshcat wheel (read once per process)."""
    path = PACKAGE_DIR.joinpath(*VIEWER_BUNDLE)
    text = path.read_text(encoding="utf-8")
    if "</script" in text.lower():  # it would end the <script> element it is inlined into
        raise RuntimeError(f"{path} contains '</script': cannot be inlined")
    return text


_STYLE = """
html, body { margin: 0; height: 100%; overflow: hidden; background: #f4f5f7;
  font: 13px/1.4 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #1d2430; }
#meshcat-pane { position: absolute; inset: 0; }
#cellplace-panel { position: absolute; left: 10px; top: 10px; max-width: 360px;
  max-height: calc(100% - 20px); overflow: auto; background: rgba(255, 255, 255, 0.92);
  border: 1px solid #cfd5dd; border-radius: 6px; padding: 8px 12px; z-index: 10; }
#cellplace-panel h1 { font-size: 15px; margin: 0 0 4px; }
#cellplace-panel p { margin: 3px 0; }
#cellplace-panel ul { margin: 4px 0; padding-left: 18px; }
#cellplace-panel .status-feasible { color: #1a7f37; font-weight: 600; }
#cellplace-panel .status-subdivided { color: #9a6700; font-weight: 600; }
#cellplace-panel .status-infeasible { color: #cf222e; font-weight: 600; }
#cellplace-panel .note { color: #6e7781; }
.legend { list-style: none; padding-left: 0 !important; }
.legend li { display: flex; align-items: center; gap: 6px; }
.swatch { display: inline-block; width: 12px; height: 12px; border-radius: 2px;
  border: 1px solid rgba(0, 0, 0, 0.25); flex: none; }
"""

_LOADER = """
(function () {
  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  var commands = JSON.parse(document.getElementById("cellplace-commands").textContent);
  for (var i = 0; i < commands.length; i++) {
    var text = atob(commands[i]);
    var bytes = new Uint8Array(text.length);
    for (var j = 0; j < text.length; j++) bytes[j] = text.charCodeAt(j);
    viewer.handle_command_bytearray(bytes);
  }
  var target = JSON.parse(document.getElementById("cellplace-commands").dataset.target || "null");
  if (target && viewer.controls) {  // the orbit centre, in the camera's y-up frame
    viewer.controls.target.set(target[0], target[1], target[2]);
    viewer.controls.update();
  }
  if (viewer.gui) viewer.gui.open();  // the Animations folder: play, pause, time scrubber
  window.cellplaceViewer = viewer;
  document.body.setAttribute("data-scene-loaded", String(commands.length));
})();
"""


@dataclass
class MeshcatPage:
    """The commands of one scene, in order, and the HTML page that replays them.

    Attributes:
        commands: each command's ``lower()`` packed with msgpack.
    """

    commands: list[bytes] = field(default_factory=list)
    camera_target: tuple[float, float, float] | None = None

    def look_at(self, eye: Array, target: Array) -> None:
        """Place the camera at ``eye`` looking at ``target`` (world, z up, metres)."""
        # The camera node is rotated to three.js' y-up: world (x, y, z) is (x, z, -y) there.
        self.add(
            SetProperty(
                "position",
                [float(eye[0]), float(eye[2]), float(-eye[1])],
                ScenePath(("Cameras", "default", "rotated", "<object>")),
            )
        )
        self.camera_target = (float(target[0]), float(target[2]), float(-target[1]))

    def add(self, command: Command) -> None:
        """Append one meshcat command (``SetObject``, ``SetTransform``, ``SetAnimation``...)."""
        self.commands.append(umsgpack.packb(command.lower()))

    @property
    def payload_bytes(self) -> int:
        """Size of the packed commands (before base64), bytes."""
        return sum(len(c) for c in self.commands)

    def html(self, title: str, panel_html: str, meta: dict[str, str] | None = None) -> str:
        """The page: ``panel_html`` (trusted markup, escaped by the caller) over the viewer.

        ``meta`` becomes ``<meta name=... content=...>`` elements (escaped here).
        """
        encoded = json.dumps([base64.b64encode(c).decode("ascii") for c in self.commands])
        target = html.escape(json.dumps(self.camera_target))
        metas = "".join(
            f'<meta name="{html.escape(k)}" content="{html.escape(v)}">'
            for k, v in (meta or {}).items()
        )
        return (
            "<!DOCTYPE html>\n"
            '<html lang="en"><head><meta charset="utf-8">'
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{html.escape(title)}</title>{metas}<style>{_STYLE}</style></head>\n"
            '<body><div id="meshcat-pane"></div>\n'
            f'<aside id="cellplace-panel">{panel_html}</aside>\n'
            f"<script>{viewer_bundle()}</script>\n"
            # JSON inside a non-script type is inert text; base64 and JSON escapes hold no '<'.
            f'<script type="application/json" id="cellplace-commands" data-target="{target}">'
            f"{encoded}</script>\n"
            f"<script>{_LOADER}</script>\n"
            "</body></html>\n"
        )
