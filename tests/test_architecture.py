"""The package's rooms and the one-way imports between them (src/beaconloc/*/__init__.py docstrings).

Every import of a beaconloc module, at module level or inside a function, is read from the source with
``ast`` and checked against the rules; the module import graph must have no cycle."""
from __future__ import annotations

import ast
from pathlib import Path

import beaconloc

PKG = Path(beaconloc.__file__).parent

#: subpackage -> the beaconloc subpackages (besides itself) it may import
ALLOWED = {
    "model": set(),
    "io": {"model"},
    "pipeline": {"_core", "model"},
    "sim": {"_core", "model", "io"},
    "live": {"_core", "model", "io", "pipeline", "sim"},
    "jobs": {"_core", "model", "io", "pipeline", "sim", "live"},
}


def _modules() -> dict:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, modules: dict) -> set:
    tree = ast.parse(path.read_text(), str(path))
    base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            cands = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                mod = ".".join(base[:len(base) - node.level + 1] + ([mod] if mod else []))
            # ``from pkg import sub``: the submodule when it is one, else the module itself
            cands = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules or f"{mod}.{a.name}" == "beaconloc._core"
                     else mod for a in node.names]
        else:
            continue
        for c in cands:
            if c == "beaconloc._core" or c.startswith("beaconloc._core."):
                found.add("beaconloc._core")
                continue
            while c and c not in modules:
                c = c.rpartition(".")[0]
            if c and c != name and c.startswith("beaconloc"):
                found.add(c)
    return found


def _graph():
    modules = _modules()
    return modules, {m: _imports(m, p, modules) for m, p in modules.items()}


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_module_lives_in_a_room():
    modules, _ = _graph()
    loose = [m for m, p in modules.items() if p.parent == PKG and m not in ("beaconloc", "beaconloc.__main__")]
    assert loose == [], f"modules outside the subpackages: {loose}"
    assert {_room(m) for m in modules} - {""} - {"__main__"} == set(ALLOWED)


def test_imports_run_one_way():
    _, graph = _graph()
    bad = []
    for m, deps in graph.items():
        room = _room(m)
        if room not in ALLOWED:
            continue  # the top-level API and __main__ may import anything
        for d in deps:
            other = _room(d)
            if other == "" and room != "jobs":  # jobs.cli reads __version__
                bad.append(f"{m} imports the top-level package ({d})")
            elif other and other != room and other not in ALLOWED[room]:
                bad.append(f"{m} ({room}) imports {d} ({other})")
    assert bad == [], "\n".join(bad)


def test_no_import_cycle():
    _, graph = _graph()
    state: dict = {}
    path: list = []

    def visit(v):
        state[v] = 1
        path.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
            if state.get(w) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(w):] + [w]))
            if w not in state:
                visit(w)
        path.pop()
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v)


def test_the_rule_checker_sees_a_violation(tmp_path):
    """The checker itself: a stage importing a job is reported."""
    modules = {"beaconloc.pipeline.x": tmp_path / "x.py", "beaconloc.jobs.cli": tmp_path / "cli.py"}
    (tmp_path / "x.py").write_text("def f():\n    from beaconloc.jobs.cli import main\n")
    assert _imports("beaconloc.pipeline.x", modules["beaconloc.pipeline.x"], modules) == {"beaconloc.jobs.cli"}
    assert "jobs" not in ALLOWED["pipeline"]
