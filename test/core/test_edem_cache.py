"""The EDEM kernel cache follows all the kernel sources (core/edem/numba_setup.py): numba
stamps a cache entry with its own file only, so a kernel that inlines code from another
module would stay stale after an edit there; the EDEM kernels are stamped with the hash
of every kernel module of the package instead."""
import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from destruction_sim.core import cache
from destruction_sim.core.edem import kernels as K
from destruction_sim.core.edem import numba_setup

EDEM = Path(numba_setup.__file__).parent


def test_every_kernel_module_is_in_the_stamp_and_the_api_modules_hold_no_kernel():
    api = set(numba_setup.EDEM_API_MODULES)
    modules = {p.name for p in EDEM.glob("*.py")}
    assert api < modules and "passes.py" in modules
    for name in modules:
        tree = ast.parse((EDEM / name).read_text())
        decorators = [d for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) for d in n.decorator_list]
        jitted = any("njit" in ast.unparse(d) or "intrinsic" in ast.unparse(d) for d in decorators)
        imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level == 1
                    for a in n.names} | {n.module for n in ast.walk(tree)
                                         if isinstance(n, ast.ImportFrom) and n.level == 1 and n.module}
        if name in api:
            assert not jitted, f"{name} holds a kernel but is left out of the cache stamp"
        else:
            assert not imported & {p[:-3] for p in api}, f"kernel module {name} imports the API modules"
    want = cache.source_tree_hash(EDEM, numba_setup.EDEM_API_MODULES)
    assert numba_setup.EDEM_SOURCE_HASH == want
    # the kernels' cache entries carry it
    for fn in (K.run_substeps, K.spring_pass, K.element_pass, K.spring_row1):
        stamp = fn._cache._impl.locator.get_source_stamp()
        assert stamp[:2] == ("source-tree", want), fn


def test_source_tree_hash_sees_every_edit_and_rename(tmp_path):
    (tmp_path / "a.py").write_text("X = 1\n")
    (tmp_path / "b.py").write_text("Y = 2\n")
    (tmp_path / "notes.txt").write_text("not a module\n")
    h0 = cache.source_tree_hash(tmp_path)
    (tmp_path / "notes.txt").write_text("changed\n")
    assert cache.source_tree_hash(tmp_path) == h0
    (tmp_path / "a.py").write_text("X = 3\n")
    h1 = cache.source_tree_hash(tmp_path)
    assert h1 != h0
    (tmp_path / "a.py").rename(tmp_path / "c.py")
    assert cache.source_tree_hash(tmp_path) != h1
    only_b = tmp_path / "only_b"
    only_b.mkdir()
    (only_b / "b.py").write_text("Y = 2\n")
    assert cache.source_tree_hash(tmp_path, exclude=("c.py",)) == cache.source_tree_hash(only_b)


LAW = """
from numba import njit

@njit(cache=True, inline="always")
def law(x):
    return x + {k}.0
"""
CALLER = """
from numba import njit
from .law import law

@njit(cache=True)
def kernel(x):
    return law(x) * 2.0
"""
RUN = """
import sys
sys.path.insert(0, sys.argv[1])
if sys.argv[3] == "stamped":
    from destruction_sim.core.edem.numba_setup import register_source_tree
    register_source_tree(sys.argv[1] + "/" + sys.argv[2])
import importlib
m = importlib.import_module(sys.argv[2] + ".caller")
print(m.kernel(1.0), sum(m.kernel.stats.cache_hits.values()))
"""


def _run(root, pkg, mode):
    env = dict(os.environ, NUMBA_CACHE_DIR="")
    env.pop("NUMBA_DISABLE_JIT", None)
    out = subprocess.run([sys.executable, "-c", RUN, str(root), pkg, mode], capture_output=True, text=True,
                         env=env, timeout=300, check=True).stdout.split()
    return float(out[0]), int(out[1])


@pytest.mark.slow     # seven fresh processes, each importing numba (~3 s each on an idle machine)
def test_an_edit_of_an_inlined_module_recompiles_its_callers(tmp_path):
    # two packages alike: a kernel (caller.py) that inlines a law from another module
    # (law.py). The law is edited after the kernel was cached. numba's own stamp keeps
    # the stale kernel (the control: what the EDEM kernels would do without the tree
    # stamp); with the package registered, the edit recompiles it.
    for pkg in ("plain", "stamped"):
        d = tmp_path / pkg
        d.mkdir()
        (d / "__init__.py").write_text("")
        (d / "law.py").write_text(textwrap.dedent(LAW.format(k=1)))
        (d / "caller.py").write_text(textwrap.dedent(CALLER))
    for pkg in ("plain", "stamped"):
        assert _run(tmp_path, pkg, pkg) == (4.0, 0)             # compiled: (1 + 1) * 2
        assert _run(tmp_path, pkg, pkg) == (4.0, 1)             # from the cache
        (tmp_path / pkg / "law.py").write_text(textwrap.dedent(LAW.format(k=5)))
    assert _run(tmp_path, "plain", "plain") == (4.0, 1)         # stale: the edit is not seen
    assert _run(tmp_path, "stamped", "stamped") == (12.0, 0)    # recompiled: (1 + 5) * 2
    assert _run(tmp_path, "stamped", "stamped") == (12.0, 1)    # and cached again
