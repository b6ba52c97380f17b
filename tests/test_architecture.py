"""The layering of the code, read from its own imports (docs/architecture.md draws it).

Every module of the package and of the node folders belongs to one layer; an import may only point to the
same layer or one below. These tests parse the sources (no module is imported), so they also see the
imports that sit inside functions."""
from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Ground floor first. A module's layer is that of its folder (snce_nav/<folder>/...) or of its own name
# (snce_nav/<module>.py); the node folders sit on top.
LAYERS: list[tuple[str, ...]] = [
    ("snce_nav", "snce_nav.errors", "snce_nav.machine"),
    ("snce_nav.sim",),
    ("snce_nav.flags",),
    ("snce_nav.snce",),
    ("snce_nav.policies",),
    ("snce_nav.data",),
    ("snce_nav.eval",),
    ("snce_nav.learn",),
    ("snce_nav.rl",),
    ("snce_nav.ros",),
    ("snce_nav.zenoh",),
    ("snce_nav.jobs",),
    ("snce_nav.studies",),
    ("snce_nav.cli",),
    ("sim_node", "policy_node", "recorder_node", "zenoh_bridge"),
]
NODE_FOLDERS = LAYERS[-1]
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    mods = {}
    for top in ("snce_nav",) + NODE_FOLDERS:
        for f in sorted((ROOT / top).rglob("*.py")):
            parts = f.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            mods[name] = f
    return mods


MODULES = _modules()


def _known(name: str) -> str | None:
    """The longest module of ours that ``name`` names or lies in."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str, path: Path) -> list[tuple[str, str | None, int]]:
    """(imported module, imported name or None, line) for every import of our code in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _known(alias.name)
                if target:
                    found.append((target, None, node.lineno))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in MODULES:
                    found.append((sub, None, node.lineno))
                else:
                    target = _known(base)
                    if target:
                        found.append((target, alias.name, node.lineno))
    return found


def _layer(module: str) -> int:
    best, rank = -1, -1
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, rank = len(p), i
    assert rank >= 0, f"{module} belongs to no layer: add its folder to LAYERS and docs/architecture.md"
    return rank


EDGES = {m: _imports(m, p) for m, p in MODULES.items()}


def test_every_module_has_a_layer():
    for module in MODULES:
        _layer(module)


def test_no_import_runs_up_a_layer():
    upward = sorted({f"{MODULES[m].relative_to(ROOT)}:{line} imports {t}"
                     for m, targets in EDGES.items() for t, _, line in targets
                     if _layer(t) > _layer(m)})
    assert not upward, "imports from a higher layer:\n" + "\n".join(upward)


def test_no_import_circle():
    graph = defaultdict(set)
    for m, targets in EDGES.items():
        for t, _, _ in targets:
            if t != m and not m.startswith(t + "."):  # a module importing its own package's __init__
                graph[m].add(t)
    # Tarjan's strongly connected components, iteratively
    index, low, stack, on, circles, counter = {}, {}, [], set(), [], [0]
    for start in MODULES:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter[0]; counter[0] += 1; stack.append(start); on.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter[0]; counter[0] += 1
                    stack.append(child); on.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop(); on.discard(w); comp.append(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    circles.append(sorted(comp))
    assert not circles, f"import circles: {circles}"


def test_no_private_name_imported_from_another_module():
    sources = dict(EDGES)
    for f in sorted((ROOT / "benchmarks").glob("*.py")):
        sources[f"benchmarks.{f.stem}"] = _imports(f"benchmarks.{f.stem}", f)
    private = [f"{m} imports {name} from {t}" for m, targets in sources.items()
               for t, name, _ in targets if name and name.startswith("_") and t != m]
    assert not private, "\n".join(private)


def test_library_never_imports_the_command_line():
    offenders = [m for m, targets in EDGES.items() if not m.startswith("snce_nav.cli")
                 and any(t.startswith("snce_nav.cli") for t, _, _ in targets)]
    assert not offenders, offenders


def test_files_are_short_or_mirror_a_reference():
    long = []
    for module, path in MODULES.items():
        text = path.read_text()
        head = "\n".join(text.splitlines()[:5]).lower()
        if text.count("\n") > MAX_LINES and "mirrors" not in head:
            long.append(f"{path.relative_to(ROOT)}: {text.count(chr(10))} lines")
    assert not long, ("split these, or say in the first lines which reference algorithm the file mirrors "
                      "operation by operation:\n" + "\n".join(long))


def test_nodes_live_in_their_own_folders():
    """Every node executable (console script ending in _node, or the bridge) is a top-level folder."""
    setup = (ROOT / "setup.py").read_text()
    for folder in NODE_FOLDERS:
        assert (ROOT / folder / "node.py").is_file(), f"{folder}/node.py is missing"
        assert f"{folder} = {folder}.node:main" in setup, f"setup.py has no console script for {folder}"


def _folder(module: str) -> str:
    parts = module.split(".")
    return parts[0] if parts[0] != "snce_nav" else (parts[1] if len(parts) > 1 else "snce_nav")


def folder_imports() -> dict[str, list[str]]:
    """Folder (or top-level module) -> the folders it imports, as docs/architecture.md lists them."""
    found = defaultdict(set)
    for m, targets in EDGES.items():
        for t, _, _ in targets:
            if _folder(m) != _folder(t):
                found[_folder(m)].add(_folder(t))
    order = sorted(found, key=lambda f: (-_layer(f if f in NODE_FOLDERS else f"snce_nav.{f}"), f))
    return {f: sorted(found[f]) for f in order}


def _table() -> str:
    return "\n".join(f"{f} -> {' '.join(targets)}" for f, targets in folder_imports().items())


def test_the_architecture_map_lists_the_real_imports():
    doc = (ROOT / "docs" / "architecture.md").read_text()
    block = doc.split("```imports\n", 1)[1].split("```", 1)[0].strip()
    assert block == _table(), ("docs/architecture.md's import table differs from the code; "
                               "regenerate it with `python tests/test_architecture.py`:\n" + _table())


if __name__ == "__main__":
    print(_table())
