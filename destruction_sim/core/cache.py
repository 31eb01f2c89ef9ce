"""On-disk cache of the deterministic, expensive parts of building a scene: the packing
(relaxation + Delaunay springs) and the clipped Voronoi cells of each object, and the
measured critical step of the built network (core/edem/sim.py, ``_measure_critical_step``).

Contract
--------
``get_or_compute(kind, key, compute)`` returns ``compute()``'s value, from
``<cache dir>/<kind>-<key>.pkl`` when a previous call stored it there. ``key(...)`` hashes
its arguments (numbers, strings, numpy arrays by dtype, shape and bytes, nested
tuples/lists/dicts) into a hex digest; callers include ``source_hash(module, ...)`` of the
code that computes the value, so a change of that code never returns a stale result.
The cache directory is ``$DSIM_CACHE_DIR``, else ``$XDG_CACHE_HOME/destruction_sim``, else
``~/.cache/destruction_sim``; ``DSIM_CACHE_DIR=off`` disables it. A file that cannot be read
(damaged, another version, someone else's) is recomputed and replaced; a directory that
cannot be written only costs the time. Files are written atomically (temporary + rename).
The files are pickles: the cache directory must be the user's own (as ~/.cache is).
"""
from __future__ import annotations

import hashlib
import inspect
import os
import pickle
import tempfile
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["cache_dir", "key", "source_hash", "source_tree_hash", "get_or_compute"]
_MAGIC = "destruction_sim-cache-1"
_warned = set()


def cache_dir() -> Path | None:
    d = os.environ.get("DSIM_CACHE_DIR")
    if d is not None:
        return None if d.strip().lower() in ("", "off", "0", "none") else Path(d)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "destruction_sim"


def _feed(h, x) -> None:
    if isinstance(x, np.ndarray):
        a = np.ascontiguousarray(x)
        h.update(f"nd{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    elif isinstance(x, dict):
        h.update(b"{")
        for k in sorted(x, key=str):
            _feed(h, str(k))
            _feed(h, x[k])
        h.update(b"}")
    elif isinstance(x, (list, tuple)):
        h.update(b"[")
        for v in x:
            _feed(h, v)
        h.update(b"]")
    elif isinstance(x, (bool, int, float, str, bytes, type(None), np.generic)):
        h.update(f"{type(x).__name__}:{x!r}".encode())
    else:
        raise TypeError(f"cache key part of type {type(x).__name__} is not hashable here")


def key(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        _feed(h, p)
    return h.hexdigest()[:32]


def source_hash(*objs) -> str:
    """Digest of the source files of modules / functions / classes."""
    h = hashlib.sha256()
    for o in objs:
        h.update(Path(inspect.getsourcefile(o)).read_bytes())
    return h.hexdigest()[:16]


def source_tree_hash(directory, exclude=()) -> str:
    """Digest of the names and contents of the ``*.py`` files directly in ``directory``
    but those named in ``exclude`` (a package of modules that depend on one another, e.g.
    the EDEM kernels: their numba cache entries are stamped with it, see
    core/edem/numba_setup.py)."""
    h = hashlib.sha256()
    for p in sorted(Path(directory).glob("*.py")):
        if p.name in exclude:
            continue
        h.update(p.name.encode() + b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def get_or_compute(kind: str, k: str, compute: Callable[[], Any]) -> Any:
    d = cache_dir()
    if d is None:
        return compute()
    path = d / f"{kind}-{k}.pkl"
    try:
        with open(path, "rb") as f:
            payload = pickle.load(f)
        if isinstance(payload, dict) and payload.get("magic") == _MAGIC and payload.get("key") == k:
            return payload["value"]
    except FileNotFoundError:
        pass
    except Exception:  # noqa: BLE001 - damaged or foreign file: recompute and replace
        pass
    value = compute()
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{kind}-", dir=d)
        with os.fdopen(fd, "wb") as f:
            pickle.dump({"magic": _MAGIC, "key": k, "value": value}, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except OSError as e:
        if str(d) not in _warned:
            _warned.add(str(d))
            warnings.warn(f"scene cache {d} not writable ({e.strerror or e}); building without it", stacklevel=2)
    return value
