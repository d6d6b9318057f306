"""The package's layers: each imports only the layers above it (README, "What is here")."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "hfojax"
# A layer and the hfojax modules it may import, besides its own.
ALLOWED = {"env": {"hfojax.errors"},
           "learner": {"hfojax.errors", "hfojax.env"},
           "runs": {"hfojax.errors", "hfojax.env", "hfojax.learner", "hfojax"},
           "study": {"hfojax.errors", "hfojax.env", "hfojax.learner", "hfojax.runs"}}
LIMITS = {"module lines": 500, "class lines": 300}


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hfojax"):
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("hfojax"))
    return found


def _layer_of(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else module


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_a_layer_imports_only_the_layers_above_it(layer):
    own = f"hfojax.{layer}"
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        for module in _imports(path):
            assert _layer_of(module) in ALLOWED[layer] | {own}, (
                f"{path.relative_to(PACKAGE.parent)} imports {module}")


def test_no_module_over_500_lines_and_no_class_over_300():
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        assert len(text.splitlines()) <= LIMITS["module lines"], path
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef):
                assert node.end_lineno - node.lineno + 1 <= LIMITS["class lines"], (
                    f"{path.relative_to(PACKAGE.parent)}: class {node.name}")
