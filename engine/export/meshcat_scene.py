"""meshcat's scene classes, without the viewer server its package ``__init__`` imports.

The replay page needs meshcat's geometry, command, animation and path classes, and its
viewer bundle (a file of the wheel). ``import meshcat`` runs the package's ``__init__``, which
also imports its ZMQ server, PIL and IPython: 0.2 s of a cold ``cellplace solve`` (measured
with ``python -X importtime``), none of it used by a page. Here the four modules are imported
under a bare package object that is taken out of ``sys.modules`` again at once, so a later
``import meshcat`` anywhere in the process runs the real ``__init__`` as usual (and finds these
modules loaded). Where meshcat was imported in full already, its modules are used as they are.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

#: The meshcat modules the replay page uses.
SCENE_MODULES = ("geometry", "commands", "animation", "path")


def _package_dir() -> Path:
    spec = importlib.util.find_spec("meshcat")
    if spec is None or spec.origin is None:
        raise ImportError("meshcat is not installed (the replay page needs its wheel)")
    return Path(spec.origin).parent


PACKAGE_DIR = _package_dir()
"""The installed meshcat package's directory (the viewer bundle is under ``viewer/dist``)."""


def _scene_modules() -> dict[str, types.ModuleType]:
    """meshcat's :data:`SCENE_MODULES`, imported without running ``meshcat/__init__.py``."""
    if "meshcat" in sys.modules:
        return {name: importlib.import_module(f"meshcat.{name}") for name in SCENE_MODULES}
    bare = types.ModuleType("meshcat")
    bare.__path__ = [str(PACKAGE_DIR)]
    bare.__file__ = str(PACKAGE_DIR / "__init__.py")
    sys.modules["meshcat"] = bare
    try:
        return {name: importlib.import_module(f"meshcat.{name}") for name in SCENE_MODULES}
    finally:
        if sys.modules.get("meshcat") is bare:
            del sys.modules["meshcat"]


_modules = _scene_modules()
geometry: Any = _modules["geometry"]
_commands: Any = _modules["commands"]
_animation: Any = _modules["animation"]

Animation: Any = _animation.Animation
AnimationClip: Any = _animation.AnimationClip
AnimationTrack: Any = _animation.AnimationTrack
SetAnimation: Any = _commands.SetAnimation
SetObject: Any = _commands.SetObject
SetProperty: Any = _commands.SetProperty
SetTransform: Any = _commands.SetTransform
ScenePath: Any = _modules["path"].Path

__all__ = [
    "PACKAGE_DIR",
    "Animation",
    "AnimationClip",
    "AnimationTrack",
    "ScenePath",
    "SetAnimation",
    "SetObject",
    "SetProperty",
    "SetTransform",
    "geometry",
]
