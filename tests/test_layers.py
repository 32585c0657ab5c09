"""Imports follow the layers of docs/architecture.md, for every module of the package.

The order is read from the doc (its line `common < data < ...`), so it is written once. Every import
counts, those inside functions too: a cycle dodged by importing late fails like any other. A package's
`__main__.py` is an entry point (it may import any layer); nothing in the package imports the entry points
outside it (the scripts, workspaces/, hydra_plugins/, bench/, tests/). Inside the evaluation, the protocol
never imports its presentation.
"""
import ast
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = "diffusion_framework"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
PROTOCOL = ["ballot", "recording", "rollout", "sweep", "votes", "vpr"]


def _layers() -> list[set[str]]:
    """The doc's order, bottom first: each layer the set of its units (a subpackage or a top-level module)."""
    lines = re.findall(r"^ {4}(common < .+)$", ARCHITECTURE.read_text(), flags=re.MULTILINE)
    assert len(lines) == 1, f"{ARCHITECTURE}: expected one indented line 'common < data < ...', found {lines}"
    return [{unit.strip() for unit in layer.split(",")} for layer in lines[0].split("<")]


def _module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted((ROOT / PACKAGE).rglob("*.py"))}
# what the package never imports: the scripts (train.py, ...), workspaces/, hydra_plugins/, bench/, the tests
OUTSIDE = {"workspaces", "hydra_plugins", "bench", "tests", *(p.stem for p in ROOT.glob("*.py")),
           *(p.stem for p in (ROOT / "tests").glob("*.py"))}


def _parse_imports(source: str, package: str) -> list[tuple[str, int]]:
    """(module imported, line) for every import in `source`, a module of `package`; relative ones resolved,
    and `from X import y` counted as importing X.y where that is a module of the package."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join([*parent, *filter(None, [base])])
            found += [(f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base, node.lineno) for a in node.names]
    return found


def _imports(name: str) -> list[tuple[str, int]]:
    path = MODULES[name]
    return _parse_imports(path.read_text(), name if path.name == "__init__.py" else name.rpartition(".")[0])


def _unit(module: str) -> str | None:
    """`env` for diffusion_framework.env.teleop.quest, `configs` for diffusion_framework.configs; None for the
    package itself."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _offences(name: str, imports: list[tuple[str, int]]) -> list[str]:
    """What module `name` may not import of `imports`, each with its line and why."""
    level = {unit: i for i, layer in enumerate(_layers()) for unit in layer}
    where = MODULES[name].relative_to(ROOT) if name in MODULES else name
    offences = []
    for imported, line in sorted(set(imports), key=lambda i: (i[1], i[0])):
        top = imported.split(".")[0]
        if top in OUTSIDE:
            offences.append(f"{where}:{line} imports {imported}, an entry point outside the package")
        if top != PACKAGE or name.endswith(".__main__") or _unit(imported) in (None, _unit(name)):
            continue
        mine, theirs = level.get(_unit(name)), level.get(_unit(imported))
        if mine is None or theirs is None or theirs >= mine:
            why = ("a unit with no layer" if mine is None or theirs is None
                   else "a package beside it in its layer" if theirs == mine else "a layer above")
            offences.append(f"{where}:{line} ({_unit(name)}) imports {imported} ({_unit(imported)}): {why}")
    return offences


def test_the_doc_places_every_unit_of_the_package_once():
    layers = _layers()
    placed = [unit for layer in layers for unit in layer]
    assert len(placed) == len(set(placed)), f"{ARCHITECTURE}: a unit in two layers: {placed}"
    units = {_unit(m) for m in MODULES} - {None}
    assert units - set(placed) == set(), (f"no layer for {sorted(units - set(placed))}: place each in the "
                                          f"order of {ARCHITECTURE.name} ('Who may import whom')")
    assert set(placed) - units == set(), f"{ARCHITECTURE.name} places what is not there: {set(placed) - units}"


def test_every_module_imports_only_its_layer_and_those_below():
    offences = [o for name in MODULES for o in _offences(name, _imports(name))]
    assert offences == [], "imports against docs/architecture.md's layers:\n" + "\n".join(offences)


def test_the_check_sees_function_level_and_relative_imports():
    late = "def main():\n    from diffusion_framework.configs import CONF_DIR\n"
    assert _parse_imports(late, "diffusion_framework.env") == [("diffusion_framework.configs", 2)]
    relative = "from . import recording\nfrom ..data import contract\n"
    assert [m for m, _ in _parse_imports(relative, "diffusion_framework.eval")] == [
        "diffusion_framework.eval.recording", "diffusion_framework.data.contract"]
    dodged = _parse_imports(late, "diffusion_framework.env")
    assert _offences("diffusion_framework.env.teleop.quest", dodged) != []     # a cycle dodged by a late import
    assert _offences("diffusion_framework.env.calibrate.__main__", dodged) == []  # an entry point may
    assert _offences("diffusion_framework.sim.scene", [("diffusion_framework.env.env", 1)]) != []
    assert _offences("diffusion_framework.env.env", [("diffusion_framework.policy", 1)]) != []  # one layer
    assert _offences("diffusion_framework.eval.sweep", [("workspaces.base_workspace", 1)]) != []


def test_the_evaluation_protocol_does_not_import_its_presentation():
    presentation = ("diffusion_framework.eval.report", "diffusion_framework.eval.evaluate")
    offenders = {m: sorted(i for i, _ in _imports(f"diffusion_framework.eval.{m}") if i.startswith(presentation))
                 for m in PROTOCOL}
    assert {m: i for m, i in offenders.items() if i} == {}
    assert "diffusion_framework.eval.sweep" in {i for i, _ in _imports("diffusion_framework.eval.report")}
