"""The package's imports run one way: no cycle between ``dmlac_jax`` modules (counting imports
inside functions too), and no module uses another module's private (``_``-prefixed) names."""

from __future__ import annotations

import ast
import os

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "dmlac_jax")


def modules() -> dict[str, str]:
    """``{dotted module name: path}`` of every module of the package."""
    out = {}
    for folder, _, files in os.walk(ROOT):
        for name in files:
            if name.endswith(".py"):
                rel = os.path.relpath(os.path.join(folder, name), os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                out[rel.removesuffix(".__init__")] = os.path.join(folder, name)
    return out


def imports(path: str, known: dict[str, str]) -> tuple[set[str], list[str]]:
    """(the package's modules ``path`` imports, the private names it takes from them)."""
    tree = ast.parse(open(path).read())
    targets, private, aliases = set(), [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known:
                    targets.add(a.name)
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module in known:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                if sub in known:  # ``from dmlac_jax import checkpoint``: the submodule itself
                    targets.add(sub)
                    aliases[a.asname or a.name] = sub
                else:
                    targets.add(node.module)
                    if a.name.startswith("_"):
                        private.append(f"{node.module}.{a.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            module = resolve(dotted(node.value), aliases)
            if module in known:
                private.append(f"{module}.{node.attr}")
    return targets, private


def resolve(name: str | None, aliases: dict[str, str]) -> str | None:
    """The module that ``name`` (``alias`` or ``alias.sub.module``) stands for, through ``aliases``."""
    parts = [] if name is None else name.split(".")
    for n in range(len(parts), 0, -1):  # the longest aliased prefix: ``import a.b`` binds ``a.b`` here
        head = ".".join(parts[:n])
        if head in aliases:
            return ".".join([aliases[head], *parts[n:]])
    return None


def dotted(node: ast.AST) -> str | None:
    """``a.b.c`` of a name or a chain of attributes on a name, else ``None``."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = dotted(node.value)
        return None if base is None else f"{base}.{node.attr}"
    return None


def graph() -> tuple[dict[str, set[str]], dict[str, list[str]]]:
    known = modules()
    edges, privates = {}, {}
    for name, path in known.items():
        targets, private = imports(path, known)
        # A package's __init__ importing its own submodules, and a submodule importing its
        # package's names, is how packages work; a cycle is between sibling modules.
        edges[name] = {t for t in targets if t != name and not name.startswith(t + ".")}
        privates[name] = private
    return edges, privates


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    found, state, stack = [], {}, []

    def visit(n):
        state[n] = "open"
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if m.startswith(n + "."):  # a package's __init__ re-exporting its submodules
                continue
            if state.get(m) == "open":
                found.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = "done"

    for n in sorted(edges):
        if n not in state:
            visit(n)
    return found


def test_no_import_cycle_between_modules():
    assert cycles(graph()[0]) == []


def test_no_module_uses_another_modules_private_names():
    assert {k: v for k, v in graph()[1].items() if v} == {}


def test_the_benchmarks_use_no_private_names_of_the_package():
    known = modules()
    folder = os.path.join(os.path.dirname(ROOT), "benchmarks")
    found = {}
    for sub, _, files in os.walk(folder):
        for name in files:
            if name.endswith(".py"):
                private = imports(os.path.join(sub, name), known)[1]
                if private:
                    found[os.path.relpath(os.path.join(sub, name), folder)] = private
    assert found == {}


def test_the_checker_sees_a_cycle_and_a_private_import(tmp_path):
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    edges, _ = graph()
    assert "dmlac_jax.training.setup" in edges["dmlac_jax.training.step"]  # the checker reads real imports
    source = tmp_path / "user.py"
    source.write_text("from dmlac_jax.checkpoint import _read, load\n"
                      "from dmlac_jax import checkpoint as ck\n"
                      "import dmlac_jax.config\n"
                      "import dmlac_jax as dj\n"
                      "ck._fill_missing({}, {}); ck.load; dmlac_jax.config._require; ck.__name__\n"
                      "dj.training.setup._SHARED_BRANCH; dj.config.validate\n")
    targets, private = imports(str(source), modules())
    assert targets == {"dmlac_jax", "dmlac_jax.checkpoint", "dmlac_jax.config"}
    assert sorted(private) == ["dmlac_jax.checkpoint._fill_missing", "dmlac_jax.checkpoint._read",
                               "dmlac_jax.config._require", "dmlac_jax.training.setup._SHARED_BRANCH"]
