"""The code's shape, read from its sources: no module reaches another's private names (nor does
a test), no file imports a file that imports it back, and no function of the add-on runs past a
screen."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted([*ROOT.glob("sar_addon/**/*.py"), *ROOT.glob("model/**/*.py"), ROOT / "build.py"])
TESTS = sorted(ROOT.glob("tests/*.py"))
LONGEST = 80  # lines a function of sar_addon/ may take, its docstring included


def module_name(path):
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in SOURCES}


def imported(path):
    """(line, module, names) of every import in `path`, at any depth, relative ones resolved."""
    here = module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, ()
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            name = ".".join(base + ([node.module] if node.module else []))
            yield node.lineno, name, tuple(a.name for a in node.names)


def ours(module):
    """Whether `module` is the project's (the add-on, the model, build.py or a test helper), not
    the standard library's or a package's, whose underscored names (os._exit) are their API."""
    top = module.split(".")[0]
    return top in ("sar_addon", "model", "build") or (ROOT / "tests" / f"{top}.py").exists()


def test_no_module_reaches_a_private_name_of_another():
    found = []
    for path in [*SOURCES, *TESTS]:
        tree = ast.parse(path.read_text())
        aliases = set()
        for line, module, names in imported(path):
            if not ours(module):
                continue
            for name in names:
                if name.startswith("_") and not name.startswith("__"):
                    found.append(f"{path.relative_to(ROOT)}:{line}: from {module} import {name}")
                aliases.add(name)
            if not names:
                aliases.add(module.split(".")[0])
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                aliases |= {a.asname for a in node.names if a.asname and ours(a.name)}
            elif isinstance(node, ast.ImportFrom):
                aliases |= {a.asname for a in node.names if a.asname and ours(node.module or "")}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
                    and node.value.id in aliases):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: "
                             f"{node.value.id}.{node.attr}")
    assert not found, "private names used outside their module:\n" + "\n".join(found)


def edges():
    """{module: {project module it imports}}: `from package import name` counts as an import of
    the submodule where there is one, else of the package."""
    out = {}
    for name, path in MODULES.items():
        out[name] = set()
        for _, module, names in imported(path):
            subs = [f"{module}.{n}" for n in names if f"{module}.{n}" in MODULES]
            out[name] |= set(subs) or ({module} if module in MODULES else set())
        out[name].discard(name)
    return out


def test_no_file_imports_a_file_that_imports_it_back():
    graph, circles = edges(), []
    state = {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                circles.append(" -> ".join(path[path.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not circles, "import circles:\n" + "\n".join(circles)


def test_the_scans_see_what_they_look_for():
    """The import graph holds the edges it should (so an empty result means something)."""
    graph = edges()
    assert "sar_addon.core.pipeline" in graph["sar_addon.blender.fill"]
    assert "sar_addon.core.sequence" in graph["sar_addon.core.pipeline"]
    assert "sar_addon.blender.keyreduce" in graph["sar_addon.blender.fill"]  # from . import x


def test_no_function_of_the_addon_is_longer_than_a_screen():
    long = []
    for path in ROOT.glob("sar_addon/**/*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > LONGEST:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.name}, {lines} lines")
    assert not long, f"functions over {LONGEST} lines:\n" + "\n".join(long)
