"""The three layers, read from the source: imports flow blocks <- graphs <- formation, no
module imports itself through others (lazy imports inside functions included), and no
module reads another object's private attribute."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("blocks", "graphs", "formation")
LAYER = {"blocks": 0, "graphs": 1, "formation": 2}
#: Modules that override python-control's private methods on purpose (checked against
#: python-control's source by tests/test_formation/test_ordered.py).
OVERRIDES = {"formation.engines.ordered", "formation.engines.blocks"}


def _modules():
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name, path):
    """The library's modules that module ``name`` imports, anywhere in its source."""
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()

    def add(target, names=()):
        for n in names:  # `from pkg import module`
            if f"{target}.{n}" in MODULES:
                found.add(f"{target}.{n}")
        if target in MODULES:
            found.add(target)

    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                add(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            add(target, [a.name for a in node.names])
    found.discard(name)
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _cycle(graph):
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == "open":
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def _without_packages(graph):
    """Edges between modules; a package's __init__ only re-exports, so an import of the
    package stands for the modules it imports."""
    return {m: {d for d in deps if MODULES[d].name != "__init__.py"}
            for m, deps in graph.items() if MODULES[m].name != "__init__.py"}


def test_no_import_cycle_between_modules():
    cycle = _cycle(_without_packages(GRAPH))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_check_can_fail():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_flow_one_way(module):
    up = [d for d in GRAPH[module] if LAYER[d.split(".")[0]] > LAYER[module.split(".")[0]]]
    assert not up, f"{module} imports the layer above: {sorted(up)}"


def _private_reads(path):
    """``obj._name`` where obj is not ``self``/``cls``/``other`` (a comparison with its own
    kind) nor a class of the module."""
    tree = ast.parse(path.read_text())
    classes = {n.name for n in ast.walk(tree) if isinstance(n, ast.ClassDef)}
    bad = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            base = node.value
            if isinstance(base, ast.Name) and base.id in {"self", "cls", "other", *classes}:
                continue
            where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
            bad.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
    return bad


@pytest.mark.parametrize("module", sorted(set(MODULES) - OVERRIDES))
def test_no_module_reads_another_objects_privates(module):
    bad = _private_reads(MODULES[module])
    assert not bad, "\n".join(bad)


def test_the_private_read_check_can_fail(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("class K:\n    def g(self, other):\n        return self._a, other._a\n"
                     "def f(fz):\n    return fz._idx\n")
    assert _private_reads(probe) == ["probe.py:5: fz._idx"]


def _index_in_loops(path):
    """``seq.index(...)`` inside a loop or a comprehension: O(len(seq)) per item, N^2 over the
    robots (issue 21: no quadratic step in a run). A module constant (UPPER_CASE) or a
    literal of fixed size is not counted."""
    bad = []

    def fixed(call):
        r = call.func.value
        return isinstance(r, ast.Constant) or (isinstance(r, ast.Name) and r.id.isupper())

    def visit(node, looping):
        if (looping and isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "index" and not fixed(node)):
            where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
            bad.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
        loop = isinstance(node, (ast.For, ast.While, ast.ListComp, ast.SetComp, ast.DictComp,
                                 ast.GeneratorExp))
        for child in ast.iter_child_nodes(node):
            visit(child, (looping or loop) and not isinstance(child, (ast.FunctionDef,
                                                                      ast.Lambda)))

    visit(ast.parse(path.read_text()), False)
    return bad


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_list_index_in_a_loop(module):
    bad = _index_in_loops(MODULES[module])
    assert not bad, "\n".join(bad)


def test_the_list_index_check_can_fail(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("NAMES = ['a']\n"
                     "def f(labels, names):\n"
                     "    ok = [NAMES.index(n) for n in names] + ['xy'.index(n) for n in names]\n"
                     "    for n in names:\n"
                     "        labels.index(n)\n"
                     "    return [list(labels).index(n) for n in names], labels.index('a')\n")
    assert _index_in_loops(probe) == ["probe.py:5: labels.index(n)",
                                      "probe.py:6: list(labels).index(n)"]
