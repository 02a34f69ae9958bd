"""The layers import downwards only: ``shared`` ← each service (its own package and ``shared``, never
another service) ← ``simulator`` ← ``evaluation`` ← ``arcas`` (the CLI). A service that imported its own
test bench, or another service's internals, would make the parts impossible to run apart."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOP = ("shared", "services", "simulator", "evaluation", "arcas")
# what each layer may import, of the project's own packages
ALLOWED = {
    "shared": {"shared"},
    "simulator": {"shared", "services", "simulator"},
    "evaluation": {"shared", "services", "simulator", "evaluation"},
}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
            if node.module == "services":  # from services import tracker
                names += [f"services.{alias.name}" for alias in node.names]
    return [n for n in names if n.split(".")[0] in TOP]


def _files(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_layer_imports_only_the_layers_below(package: str) -> None:
    bad = [
        f"{path.relative_to(REPO)}: {name}"
        for path in _files(package)
        for name in _imports(path)
        if name.split(".")[0] not in ALLOWED[package]
    ]
    assert not bad, bad


def test_a_service_imports_only_itself_and_shared() -> None:
    bad = []
    for path in _files("services"):
        parts = path.relative_to(REPO / "services").parts
        own = f"services.{parts[0]}" if len(parts) > 1 else None
        for name in _imports(path):
            if name == "services" or name.startswith("shared"):
                continue
            if own is None or not (name == own or name.startswith(own + ".")):
                bad.append(f"{path.relative_to(REPO)}: {name}")
    assert not bad, bad
