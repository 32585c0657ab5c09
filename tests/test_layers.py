"""Imports follow the data flow: protocol modules of the evaluation never import its presentation."""
import ast
import pathlib

EVAL = pathlib.Path(__file__).resolve().parent.parent / "diffusion_framework" / "eval"
PROTOCOL = ["ballot", "recording", "rollout", "sweep", "votes", "vpr"]


def _imports(module: str) -> set[str]:
    tree = ast.parse((EVAL / f"{module}.py").read_text())
    return {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module} | \
           {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}


def test_the_evaluation_protocol_does_not_import_its_presentation():
    offenders = {m: sorted(i for i in _imports(m) if i.startswith(("diffusion_framework.eval.report",
                                                                  "diffusion_framework.eval.evaluate")))
                 for m in PROTOCOL}
    assert {m: i for m, i in offenders.items() if i} == {}
    assert "diffusion_framework.eval.sweep" in _imports("report")  # the direction that is allowed
