"""model/ and sim_scenes/ read datasets and take settings as arguments: no module of theirs
imports server/ (docs/architecture.md, "The one-way chain"). Read from the source with ast, so
imports inside functions count too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def arrows_into_server(package: str) -> list[str]:
    return sorted(f"{path.relative_to(ROOT)} -> {name}" for path in (ROOT / package).rglob("*.py")
                  for name in imported_modules(path) if name == "server" or name.startswith("server."))  # fmt: skip


def test_model_and_sim_scenes_never_import_the_server() -> None:
    assert arrows_into_server("model") == []
    assert arrows_into_server("sim_scenes") == []


def test_the_walk_sees_imports_inside_functions(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from server.config import get_settings\n    import server.db\n")
    assert imported_modules(module) == {"server.config", "server.db"}
