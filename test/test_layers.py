"""The package's import layers, read from the source with ``ast`` (nothing is imported).

Layers, lowest first; a module imports only from its own layer or lower ones:

    0  core          destruction_sim.core (pure numpy/numba; never rclpy), the package root
    1  render        destruction_sim.render (moderngl renderer, video, markers)
    2  messages      destruction_sim.messages (numpy <-> message fields, messages -> renderer),
                     destruction_sim.bag (rosbag2 MCAP files)
    3  nodes         destruction_sim.nodes (rclpy nodes), destruction_sim.pipeline (the same
                     frame loop in one process)
    4  cli           destruction_sim.cli (dsim), destruction_sim.bench (dsim bench)

Every import counts, at module level and inside functions, and the module graph they make
has no cycle. An import inside a function is allowed only to defer an expensive or optional
import, and says so on its line (or the line above): ``# deferred: <reason>``; a standard
library module is never expensive enough.
"""
from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "destruction_sim"

LAYERS = {
    "destruction_sim.core": 0, "destruction_sim": 0,
    "destruction_sim.render": 1,
    "destruction_sim.messages": 2, "destruction_sim.bag": 2,
    "destruction_sim.nodes": 3, "destruction_sim.pipeline": 3,
    "destruction_sim.cli": 4, "destruction_sim.bench": 4,
}

# Files whose function-level imports are not checked yet (layers and cycles are: they hold
# everywhere). Each entry is owned by other work in progress; shrink this list as it lands.
NOT_YET_CLEANED = {
}
# Single function-level imports left as they are for the same reason: (file, imported module).
NOT_YET_CLEANED_IMPORTS = {
}

DEFERRED = re.compile(r"#\s*deferred:\s*\S.{8,}")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _is_package(mod: str) -> bool:
    return MODULES.get(mod, Path()).name == "__init__.py"


def _targets(node, mod: str) -> list[str]:
    """Modules an import statement loads (``from pkg import sub`` -> pkg.sub when that is a module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = mod.split(".") if _is_package(mod) else mod.split(".")[:-1]
        pkg = pkg[:len(pkg) - (node.level - 1)]
        base = ".".join(pkg + ([base] if base else []))
    subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES]
    return subs if len(subs) == len(node.names) else [base] + subs


def _imports_of(mod: str, path: Path, src: str) -> list:
    """(module, file, line, imported module, in a function) for each import in ``src``."""
    out = []

    def walk(node, in_func):
        for ch in ast.iter_child_nodes(node):
            if isinstance(ch, (ast.Import, ast.ImportFrom)):
                out.extend((mod, path, ch.lineno, t, in_func) for t in _targets(ch, mod))
            walk(ch, in_func or isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))
    walk(ast.parse(src, str(path)), False)
    return out


def _imports():
    return [row for mod, path in MODULES.items() for row in _imports_of(mod, path, path.read_text())]


IMPORTS = _imports()


def _layer(mod: str):
    best = max((k for k in LAYERS if mod == k or mod.startswith(k + ".")), key=len, default=None)
    return None if best is None else LAYERS[best]


def _ours(mod: str) -> bool:
    return mod == "destruction_sim" or mod.startswith("destruction_sim.")


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_every_module_has_a_layer():
    assert [m for m in MODULES if _layer(m) is None] == []


def test_no_module_imports_from_a_higher_layer():
    bad = [f"{_rel(p)}:{ln} ({_layer(m)}) imports {t} ({_layer(t)})"
           for m, p, ln, t, _f in IMPORTS if _ours(t) and _layer(t) > _layer(m)]
    assert bad == [], "\n".join(bad)


def _internal_graph():
    g = {m: set() for m in MODULES}
    for m, _p, _ln, t, _f in IMPORTS:
        # the closest module of the package (``from destruction_sim.core.scene import build``)
        while t and t not in MODULES:
            t = t.rpartition(".")[0]
        if t and t != m:
            g[m].add(t)
    return g


def _cycles(g):
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, comps, counter = {}, {}, set(), [], [], [0]
    for root in g:
        if root in index:
            continue
        work = [(root, iter(sorted(g[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(g[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        comps.append(sorted(comp))
    return comps


def test_no_import_cycle():
    assert _cycles(_internal_graph()) == []


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _skipped(path: Path, target: str) -> bool:
    rel = _rel(path)
    return any(rel == k or (k.endswith("/") and rel.startswith(k)) for k in NOT_YET_CLEANED) or \
        (rel, target) in NOT_YET_CLEANED_IMPORTS


def _deferred_problems(rows, source_lines) -> list[str]:
    bad = []
    for _m, p, ln, t, in_func in rows:
        if not in_func or _skipped(p, t):
            continue
        src = source_lines(p)
        here = src[ln - 1] + " " + (src[ln - 2] if ln >= 2 else "")
        if t.split(".")[0] in sys.stdlib_module_names:
            bad.append(f"{_rel(p)}:{ln}: {t} is in the standard library: import it at module level")
        elif not DEFERRED.search(here):
            bad.append(f"{_rel(p)}:{ln}: {t} imported inside a function without '# deferred: <reason>'")
    return bad


def test_function_level_imports_are_deferrals_with_a_reason():
    cache = {}
    bad = _deferred_problems(IMPORTS, lambda p: cache.setdefault(p, p.read_text().splitlines()))
    assert bad == [], "\n".join(bad)


def test_allow_lists_name_existing_files():
    for k in NOT_YET_CLEANED:
        assert (ROOT / k).exists(), k
    for f, t in NOT_YET_CLEANED_IMPORTS:
        assert any(_rel(p) == f and tt == t and in_func for _m, p, _ln, tt, in_func in IMPORTS), \
            f"{f} no longer imports {t} in a function: drop it from NOT_YET_CLEANED_IMPORTS"


@pytest.mark.parametrize("src,expect", [
    ("import json\nimport numpy\n", []),
    ("def f():\n    import json\n", ["standard library"]),
    ("def f():\n    import scipy.optimize\n", ["without"]),
    ("def f():\n    # deferred: 0.8 s to import, one rare caller\n    import scipy.optimize\n", []),
    ("def f():\n    from destruction_sim.core import cells  # deferred: numba kernels, rarely used\n", []),
    ("class A:\n    def f(self):\n        return lambda: __import__('x')\n    def g(self):\n"
     "        from .. import render\n", ["without"]),
])
def test_deferral_rule_on_examples(src, expect):
    """The check itself, on sources of a module that does not exist (core/_probe.py)."""
    p = PKG / "core" / "_probe.py"
    found = _deferred_problems(_imports_of("destruction_sim.core._probe", p, src), lambda _p: src.splitlines())
    assert len(found) == len(expect) and all(e in f for e, f in zip(expect, found)), found
