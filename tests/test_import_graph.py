"""The package import graph: no circles, no import from a lower layer up to a higher one, and no
private helper imported across modules (counting imports inside functions too: a late import hides
a circle or an upward reach from Python, not from the reader)."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Folder -> the package it installs as (pyproject's package-dir).
PACKAGES = {"saps_mjx": "saps_mjx", "operators": "saps_mjx.operators", "scenes": "saps_mjx.scenes",
            "experiments": "saps_mjx.experiments"}

# Bottom to top, in the order a run's data flows: each layer is folders of the tree (the package's own
# __init__ aside, no module sits loose in saps_mjx/), and a module may import its own layer and those below.
LAYERS = (
    ("foundation", ("saps_mjx", "saps_mjx.core", "saps_mjx.io")),
    ("models", ("saps_mjx.sim", "saps_mjx.policies", "saps_mjx.scenes", "saps_mjx.operators")),
    ("backends and statistics", ("saps_mjx.backends", "saps_mjx.statistics")),
    ("rollout", ("saps_mjx.rollout",)),
    ("reports", ("saps_mjx.reports",)),
    ("workflows", ("saps_mjx.analyses", "saps_mjx.store", "saps_mjx.traces", "saps_mjx.pilot")),
    ("studies", ("saps_mjx.experiments",)),
    ("library workflows", ("saps_mjx.workflows",)),
    ("command line", ("saps_mjx.cli",)),
)
MOST_MODULES_A_FOLDER = 16  # a folder a reader takes in at a glance


def module_names() -> dict[str, pathlib.Path]:
    out = {}
    for folder, package in PACKAGES.items():
        for path in (ROOT / folder).rglob("*.py"):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            parts = parts[:-1] if parts[-1] == "__init__" else parts
            out[".".join((package, *parts))] = path
    return out


def imports_of(name: str, path: pathlib.Path, modules: dict) -> dict[str, set[str]]:
    """The project modules ``name`` imports anywhere in its file (its own packages excluded), each with
    the names it takes from them."""
    is_package = path.name == "__init__.py"
    found: dict[str, set[str]] = {}
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                anchor = name.split(".") if is_package else name.split(".")[:-1]
                base = ".".join(anchor[:len(anchor) - node.level + 1] + ([base] if base else []))
            targets = [(f"{base}.{a.name}", None) if f"{base}.{a.name}" in modules else (base, a.name)
                       for a in node.names]
        else:
            continue
        for t, taken in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and not name.startswith(t + ".") and t != name:
                found.setdefault(t, set()).update([taken] if taken else [])
    return found


def layer_of(module: str) -> int:
    best = None
    for level, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > best[1]):
                best = (level, len(prefix))
    assert best is not None, f"{module}: in no layer of LAYERS; add it where it belongs"
    return best[0]


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node):
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = 2
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def the_graph():
    modules = module_names()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def test_the_import_graph_has_no_circles():
    graph = {name: set(targets) for name, targets in the_graph().items()}
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


# The package's public shortcuts (saps_mjx.load), imported on first use by its __getattr__: the
# package is the foundation for what it imports eagerly, and the front door for these.
LAZY_EXPORTS = {("saps_mjx", "saps_mjx.reports.dataframes")}


def test_no_module_imports_from_a_higher_layer():
    upward = [f"{name} ({LAYERS[layer_of(name)][0]}) imports {t} ({LAYERS[layer_of(t)][0]})"
              for name, targets in the_graph().items() for t in targets
              if layer_of(t) > layer_of(name) and (name, t) not in LAZY_EXPORTS]
    assert not upward, "\n".join(upward)


def test_no_private_helper_is_imported_from_another_module():
    private = [f"{name} imports {n} from {t}" for name, targets in the_graph().items()
               for t, taken in targets.items() for n in taken if n.startswith("_") and not n.startswith("__")]
    assert not private, "\n".join(private)


def folders() -> dict[str, list[str]]:
    """Each package folder of the tree (as its import name) with the modules directly in it."""
    found: dict[str, list[str]] = {}
    for name, path in module_names().items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found.setdefault(package, []).append(name)
    return found


def test_the_layers_are_the_folders():
    layered = {prefix for _, prefixes in LAYERS for prefix in prefixes}
    top_folders = {p for p in folders() if p.count(".") == 1}
    assert top_folders | {"saps_mjx"} == layered, "folders and LAYERS differ: " + \
        ", ".join(sorted(top_folders ^ (layered - {"saps_mjx"})))
    loose = [m for m in folders()["saps_mjx"] if m != "saps_mjx"]
    assert not loose, f"modules outside a layer's folder: {loose}"


def test_no_folder_holds_too_many_modules():
    crowded = {p: len(ms) for p, ms in folders().items() if len(ms) - 1 > MOST_MODULES_A_FOLDER}
    assert not crowded, crowded


def test_the_checks_find_what_they_look_for():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a"}}) is None
    assert layer_of("saps_mjx.cli.run") > layer_of("saps_mjx.rollout.run") > layer_of("saps_mjx.scenes.base")
    assert layer_of("saps_mjx") == 0  # the package itself, not the longest prefix of everything
