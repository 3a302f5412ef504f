"""The package's layout: imports flow one way, and no module reads another's private names."""

import ast
from pathlib import Path

import chuteflow

ROOT = Path(chuteflow.__file__).parent


def _modules() -> dict[str, ast.Module]:
    out = {}
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        name = ".".join(rel.parts)
        if name.endswith(".__init__"):
            name = name[: -len(".__init__")]
        out[name] = ast.parse(path.read_text())
    return out


def _is_package(name: str) -> bool:
    return (ROOT.parent / name.replace(".", "/") / "__init__.py").exists()


def _imports(name: str, tree: ast.Module) -> set[str]:
    """Modules of the package that ``name`` imports anywhere (functions included), leaving out
    imports only made for type checkers."""
    pkg = name if _is_package(name) else name.rsplit(".", 1)[0]
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for n in ast.walk(node))
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for alias in node.names:
                full = f"{mod}.{alias.name}"
                out.add(full if full.replace(".", "/") and _exists(full) else mod)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return {m for m in out if m.startswith("chuteflow") and m != name}


def _exists(name: str) -> bool:
    p = ROOT.parent / name.replace(".", "/")
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def _circle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the directed graph (as the list of its nodes, first repeated), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n in graph and n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_the_circle_finder_finds_a_circle():
    assert _circle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert _circle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_package_has_no_import_circle():
    mods = _modules()
    graph = {m: _imports(m, t) for m, t in mods.items()}
    # Importing a.b.c from outside the package a.b runs a.b's __init__ first (the top package
    # excepted: it imports the public API of all of them).
    for m, deps in graph.items():
        for d in list(deps):
            parts = d.split(".")
            for k in range(2, len(parts)):
                pkg = ".".join(parts[:k])
                if not (m + ".").startswith(pkg + ".") and pkg in graph:
                    deps.add(pkg)
    assert _circle(graph) is None, "import circle: " + " -> ".join(_circle(graph) or [])
    assert "chuteflow.engine.cpu" in graph and graph["chuteflow.engine.cpu"]


def test_no_module_reads_another_modules_private_names():
    bad = []
    for name, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                bad += [f"{name}: from {node.module} import {a.name}" for a in node.names
                        if a.name.startswith("_")]  # fmt: skip
            own = isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and \
                node.value.id in ("self", "cls")  # fmt: skip
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not own \
                    and not node.attr.startswith("__"):  # fmt: skip
                bad.append(f"{name}:{node.lineno}: {ast.unparse(node)}")
    assert not bad, "\n".join(bad)


def test_the_package_version_is_the_one_pyproject_gives():
    import tomllib

    meta = tomllib.loads((ROOT.parent.parent / "pyproject.toml").read_text())
    assert chuteflow.__version__ == meta["project"]["version"]
