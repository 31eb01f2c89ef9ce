"""Where scene files are: the built-in scenes (``config/*.yaml``) by name, or a path.

``config_dirs()`` lists the folders of the built-in scenes: the ``config/`` beside the
package when it runs from a checkout (the source of truth, with any files the scenes refer
to), then the installed package's share dir (``share/destruction_sim/config``, found through
the ament index as ``ros2 run`` finds packages), which is all an installed package has. ``scene_path(name)`` is a built-in scene's file,
``resolve_scene(ref)`` a name or a path to a params YAML; an unknown one is refused with
``ConfigError("scene", ...)`` listing the known names. Cheap to import (no numba).
"""
from __future__ import annotations

import difflib
import os

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

from .params import ConfigError

__all__ = ["CONFIG_DIR", "config_dirs", "scene_names", "scene_path", "resolve_scene"]

# the checkout's scenes (an installed package has them in its share dir only)
CONFIG_DIR = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", "..", "config"))


def config_dirs() -> list[str]:
    """Folders of the built-in scenes, the checkout's first."""
    dirs = [CONFIG_DIR]
    try:
        dirs.append(os.path.join(get_package_share_directory("destruction_sim"), "config"))
    except (PackageNotFoundError, OSError):   # not installed, or no AMENT_PREFIX_PATH
        pass
    return [d for d in dirs if os.path.isdir(d)]


def scene_names(config_dir: str | None = None) -> list[str]:
    """Names of the scene files (``NAME.yaml``) in ``config_dir`` or every ``config_dirs()``."""
    dirs = [config_dir] if config_dir else config_dirs()
    return sorted({fn[:-5] for d in dirs if os.path.isdir(d) for fn in os.listdir(d) if fn.endswith(".yaml")})


def scene_path(name: str, config_dir: str | None = None) -> str:
    """File of the built-in scene ``name`` (``ConfigError`` naming the closest one if unknown)."""
    for d in ([config_dir] if config_dir else config_dirs()):
        p = os.path.join(d, name + ".yaml")
        if os.path.isfile(p):
            return p
    names = scene_names(config_dir)
    close = difflib.get_close_matches(name, names, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    raise ConfigError("scene", f"unknown scene '{name}'{hint} (built-in scenes: {', '.join(names) or 'none'}; "
                      "or give a path to a params YAML file)")


def resolve_scene(ref: str) -> str:
    """Absolute path of a scene given by name (a built-in scene) or as a path to a params YAML."""
    if ref.endswith((".yaml", ".yml")) or "/" in ref:
        if not os.path.isfile(ref):
            raise ConfigError("scene", f"scene file {ref} does not exist")
        return os.path.abspath(ref)
    return os.path.abspath(scene_path(ref))
