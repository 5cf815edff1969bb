"""The package's architecture, checked: sub-packages in floors, each importing only the floors below
it (function-local imports count), no import cycles between sub-packages; the public API resolves."""
from __future__ import annotations

import ast
import importlib
import importlib.util
from pathlib import Path

import pytest

import fastron_ompl

# floor by floor, lowest first: a module may import its own floor and the ones before it
FLOORS = [
    ["fastron_ompl.errors", "fastron_ompl.validation"],
    ["fastron_ompl.geometry"],
    ["fastron_ompl.models"],
    ["fastron_ompl.probabilistic"],
    ["fastron_ompl.world"],
    ["fastron_ompl.tracking"],
    ["fastron_ompl.dynamic"],
    ["fastron_ompl.ompl_adapters", "fastron_ompl.path_risk"],
    ["fastron_ompl.viz"],
    ["fastron_ompl.planners"],
    ["fastron_ompl.cli"],
]


def _unit(module: str) -> str:
    """The floor entry a module belongs to (its sub-package, or the top-level module itself)."""
    for floor in FLOORS:
        for unit in floor:
            if module == unit or module.startswith(unit + "."):
                return unit
    raise AssertionError(f"{module}: not on any floor of tests/test_layout.py: add it")


def _floor(unit: str) -> int:
    return next(i for i, floor in enumerate(FLOORS) if unit in floor)


def _modules():
    """(module name, source path) of every module of the installed package, sub-packages mapped
    from other folders (planners/, viz/) included."""
    out = []
    for pkg in ["fastron_ompl", *(u for floor in FLOORS for u in floor if "." in u)]:
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            continue
        for path in sorted(Path(next(iter(spec.submodule_search_locations))).glob("*.py")):
            name = pkg if path.stem == "__init__" else f"{pkg}.{path.stem}"
            if pkg == "fastron_ompl" and path.stem != "__init__":
                out.append((name, path))
            elif pkg != "fastron_ompl":
                out.append((name, path))
    return out


def _imports(name: str, path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    package = name if path.stem == "__init__" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            if mod.startswith("fastron_ompl"):
                found.add(mod)
                found.update(f"{mod}.{a.name}" for a in node.names if importlib.util.find_spec(mod) and
                             _is_module(f"{mod}.{a.name}"))
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("fastron_ompl"))
    return found


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


MODULES = _modules()


def test_every_module_is_on_a_floor_and_imports_only_floors_below():
    assert len(MODULES) > 40            # the walk found the package (and planners/, viz/ through the mapping)
    bad = []
    for name, path in MODULES:
        if name == "fastron_ompl":
            continue                    # the public API: names resolved on first use
        me = _floor(_unit(name))
        for dep in _imports(name, path):
            if dep == "fastron_ompl":
                continue
            theirs = _floor(_unit(dep))
            if theirs > me:
                bad.append(f"{name} (floor {me}) imports {dep} (floor {theirs})")
    assert not bad, "imports from a floor above:\n" + "\n".join(bad)


def test_no_import_cycle_between_sub_packages():
    graph: dict[str, set[str]] = {}
    for name, path in MODULES:
        if name == "fastron_ompl":
            continue
        u = _unit(name)
        graph.setdefault(u, set()).update(_unit(d) for d in _imports(name, path) if d != "fastron_ompl")
    for u in graph:
        graph[u].discard(u)

    def visit(u, stack):
        assert u not in stack, "import cycle: " + " -> ".join([*stack, u])
        for v in graph.get(u, ()):
            visit(v, [*stack, u])

    for u in graph:
        visit(u, [])


def test_no_module_left_at_the_old_paths():
    root = Path(fastron_ompl.__file__).parent
    top = sorted(p.stem for p in root.glob("*.py"))
    assert top == ["__init__", "errors", "ompl_adapters", "path_risk", "validation"], top


@pytest.mark.parametrize("name", fastron_ompl.__all__)
def test_public_api_resolves(name):
    assert getattr(fastron_ompl, name) is not None


def test_unknown_api_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such_thing"):
        fastron_ompl.no_such_thing  # noqa: B018


def test_shipped_scene_loads_by_name():
    scene = fastron_ompl.load_scene("panda_shelf")
    assert scene.name == "panda_shelf" and scene.path.is_file()
    with pytest.raises(fastron_ompl.SceneError, match="no_such_scene"):
        fastron_ompl.load_scene("no_such_scene")


def test_cli_imports_only_the_chosen_command(capsys):
    """``fastron-ompl --help`` lists every sub-command without importing their modules; a
    sub-command's module that fails to import is an error, not a missing command."""
    import sys

    from fastron_ompl.cli import main as cli

    before = set(sys.modules)
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert all(name in out for name in cli.COMMANDS)
    loaded = set(sys.modules) - before
    assert not any(m.startswith("fastron_ompl.cli.") and m != "fastron_ompl.cli.main" for m in loaded), loaded
    cli.COMMANDS["broken"] = ("fastron_ompl.no_such_module", "a command whose module is missing")
    try:
        with pytest.raises(ModuleNotFoundError):
            cli.main(["broken"])
    finally:
        del cli.COMMANDS["broken"]
