"""The layers of docs/explanation/architecture.md, read from the import graph
of the source (every import statement, at module level or inside a
function): no module imports a layer above its own, no two modules import
each other round a circle, nothing below the CLI imports it, and ``hil/``
itself holds at most six modules. The checker is held to a graph with one
arrow up and one circle, which it must report (its negative control)."""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("bus", "plant_fmu", "firmware_model", "hil")

#: the layers, lowest first; a module may import its own layer's modules and those of any layer below
LAYERS = (
    ("bus",),
    ("plant_fmu", "firmware_model"),
    ("hil", "hil.errors", "hil.signals", "hil.outputs"),
    ("hil.design",),
    ("hil.engine",),
    ("hil.analysis",),
    ("hil.settings",),
    ("hil.campaigns", "hil.calibration"),
    ("hil.rig", "hil.view"),
    ("hil.commands",),
    ("hil.cli", "hil.__main__"),
)


def layer_of(module: str) -> tuple[int, str]:
    """(rank, the layer's unit: the longest prefix of ``module`` named in LAYERS)."""
    best = None
    for rank, names in enumerate(LAYERS):
        for name in names:
            if module == name or module.startswith(name + "."):
                if best is None or len(name) > len(best[1]):
                    best = (rank, name)
    assert best is not None, f"{module}: in no layer"
    return best


def modules() -> dict[str, pathlib.Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = p
    return out


def imports(name: str, path: pathlib.Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports (``from a import b`` counts as
    ``a.b`` where that is a module, else ``a``)."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
            for t in targets:
                while t and t not in known:
                    t = t.rpartition(".")[0]
                if t:
                    found.add(t)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            if base.split(".")[0] not in PACKAGES:
                continue
            for a in node.names:
                full = f"{base}.{a.name}"
                found.add(full if full in known else base)
    found.discard(name)
    return {f for f in found if f in known}


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports(name, path, known) for name, path in mods.items()}


def arrows_up(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, targets in g.items():
        ra, la = layer_of(a)
        for b in targets:
            rb, lb = layer_of(b)
            if rb > ra:
                bad.append(f"{a} ({la}) imports {b} ({lb}), a layer above")
    return sorted(bad)


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, on, stack, out = {}, {}, set(), [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    import sys

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_checker_reports_an_arrow_up_and_a_circle():
    g = {"hil.design.lqr": {"hil.engine.loop"}, "hil.engine.loop": {"hil.engine.spec"},
         "hil.engine.spec": {"hil.engine.loop"}, "bus.frames": set()}
    assert arrows_up(g) == ["hil.design.lqr (hil.design) imports hil.engine.loop (hil.engine), a layer above"]
    assert cycles(g) == [["hil.engine.loop", "hil.engine.spec"]]


def test_the_graph_is_read():
    g = graph()
    assert len(g) > 90
    # a few arrows that must be seen, of each form: from-import of a module, of a name, inside a function
    assert "hil.engine.loop" in g["hil.engine.spec"] or "hil.engine.lockstep" in g["hil.engine.spec"]
    assert "bus.frames" in g["hil.rig.plant"]
    assert sum(len(t) for t in g.values()) > 300


def test_no_arrow_points_up():
    assert arrows_up(graph()) == []


def test_no_circle_of_modules():
    assert cycles(graph()) == []


def test_nothing_below_the_cli_imports_it():
    g = graph()
    bad = [f"{a} imports {b}" for a, targets in g.items() for b in targets
           if (b == "hil.cli" or b.startswith("hil.commands")) and not (a == "hil.cli" or a.startswith("hil.commands")
                                                                         or a == "hil.__main__")]
    assert bad == []


def test_hil_itself_holds_at_most_six_modules_and_each_package_says_what_it_owns():
    top = sorted(p.name for p in (ROOT / "hil").glob("*.py"))
    assert len(top) <= 6, top
    for init in (ROOT / "hil").glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and "May import" in doc, f"{init.relative_to(ROOT)}: its docstring must say what it owns and " \
                                            f"what it may import"
