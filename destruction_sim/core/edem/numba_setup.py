"""Process-wide numba settings for the EDEM kernels; imported first by the package.

1. Threading layer: OpenMP unless the user chose one (NUMBA_THREADING_LAYER or
   NUMBA_THREADING_LAYER_PRIORITY). On a 2-core machine TBB made a 2-thread prange
   several times slower than one thread, OpenMP twice as fast. This only takes effect
   if no parallel kernel has run yet.

2. The on-disk kernel cache follows all the EDEM sources. numba's ``cache=True`` stamps
   a function's cache entry with its own source file only, while the EDEM kernels
   inline laws, intrinsics and passes from several files: an edit to one of them would
   leave the compiled callers in the others stale. Here every ``cache=True`` function
   defined in a file of a registered package directory gets, as its source stamp, the
   hash of the ``*.py`` files of that directory (``core.cache.source_tree_hash``) with
   numba's own stamp of its file: an edit to any of them makes every cache entry of
   the package stale (numba then compiles again and overwrites it). The EDEM package
   leaves out of the hash only its Python-side API, sim.py and state.py, which no
   kernel module imports (test/core/test_edem_cache.py checks both). The entries stay
   where numba puts them (``__pycache__``, ``NUMBA_CACHE_DIR`` or the user-wide cache).
"""

from __future__ import annotations

import os

import numba
from numba.core import caching

from ..cache import source_tree_hash

if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

_TREES: dict[str, str] = {}      # registered package directory -> hash of its sources


def _tree_of(py_file):
    d = os.path.dirname(os.path.abspath(py_file))
    return d if d in _TREES else None


class _TreeStampMixin:
    """A numba cache locator whose source stamp is the hash of the function's package
    directory, for functions in a registered directory (None, i.e. not this locator,
    for any other)."""

    def get_source_stamp(self):
        return ("source-tree", _TREES[_tree_of(self._py_file)], super().get_source_stamp())

    @classmethod
    def from_function(cls, py_func, py_file):
        if _tree_of(py_file) is None:
            return None
        return super().from_function(py_func, py_file)


class _TreeUserProvided(_TreeStampMixin, caching.UserProvidedCacheLocator):
    pass


class _TreeInTree(_TreeStampMixin, caching.InTreeCacheLocator):
    pass


class _TreeUserWide(_TreeStampMixin, caching.UserWideCacheLocator):
    pass


_LOCATORS = (_TreeUserProvided, _TreeInTree, _TreeUserWide)   # numba's own order of the three


def register_source_tree(directory, exclude=()) -> str:
    """Stamp the cache entries of the ``cache=True`` functions defined in ``directory``
    (decorated from now on) with the hash of its ``*.py`` files but ``exclude`` (names).
    Returns the hash."""
    d = os.path.abspath(os.fspath(directory))
    _TREES[d] = source_tree_hash(d, exclude)
    for cls in reversed(_LOCATORS):
        if cls not in caching.CacheImpl._locator_classes:
            caching.CacheImpl._locator_classes.insert(0, cls)
    return _TREES[d]


#: EDEM modules without kernels, imported by no kernel module: left out of the stamp
EDEM_API_MODULES = ("sim.py", "state.py", "critical_dt.py")
#: hash of the EDEM kernel sources: part of the stamp of every EDEM kernel's cache entry
EDEM_SOURCE_HASH = register_source_tree(os.path.dirname(os.path.abspath(__file__)), EDEM_API_MODULES)
