"""The layer rules of docs/architecture.md, checked on the imports of every module (an AST walk)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "src" / "dynmap_cli"

#: what a layer must not import: other layers of dynmap_cli ("dynmap_cli.X") or third-party packages
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "core": (
        "dynmap_cli.io",
        "dynmap_cli.bags",
        "dynmap_cli.commands",
        "dynmap_cli.mapping",
        "dynmap_cli.cli",
        "dynmap_cli.config",
        "dynmap_cli.replay",
        "yaml",
        "click",
        "rosbags",
        "mcap",
        "matplotlib",
    ),
    "io": ("dynmap_cli.commands", "dynmap_cli.mapping", "dynmap_cli.cli", "dynmap_cli.bags", "click"),
    "bags": ("dynmap_cli.commands", "dynmap_cli.mapping", "dynmap_cli.cli", "dynmap_cli.io", "click"),
    "mapping": ("dynmap_cli.commands", "dynmap_cli.cli", "click"),
    "commands": ("dynmap_cli.cli", "click"),
}


def imports_of(path: Path) -> set[str]:
    """Every module ``path`` imports (absolute names, relative imports resolved), at any depth."""
    rel = path.relative_to(PKG.parent).with_suffix("")
    return imports_in(path.read_text(encoding="utf-8"), list(rel.parts[:-1]))


def imports_in(src: str, package: list[str]) -> set[str]:
    """Every module (and ``module.name``) the source ``src`` of a module in ``package`` imports."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package[: len(package) - node.level + 1]
                base = ".".join([*parent, *([base] if base else [])])
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def _modules(layer: str) -> list[Path]:
    return sorted((PKG / layer).rglob("*.py"))


def _hits(name: str, banned: tuple[str, ...]) -> bool:
    return any(name == b or name.startswith(b + ".") for b in banned)


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports(layer: str) -> None:
    assert _modules(layer), f"no modules in {layer}/"
    bad = [
        f"{p.relative_to(PKG)} imports {name}"
        for p in _modules(layer)
        for name in sorted(imports_of(p))
        if _hits(name, FORBIDDEN[layer])
    ]
    assert not bad, "\n".join(bad)


def test_no_command_imports_another_command() -> None:
    commands = {p.stem for p in _modules("commands") if p.stem != "__init__"}
    assert {"process", "merge", "batch"} <= commands
    bad = []
    for p in _modules("commands"):
        for name in imports_of(p):
            parts = name.split(".")
            if parts[:2] == ["dynmap_cli", "commands"] and len(parts) > 2 and parts[2] in commands - {p.stem}:
                bad.append(f"{p.name} imports {name}")
    assert not bad, "\n".join(bad)


#: numeric and image libraries: the work of a stage, never of a command module
STAGE_LIBRARIES = ("numpy", "scipy", "numba", "PIL", "matplotlib")


def test_command_modules_hold_no_stage_logic() -> None:
    """A command module computes nothing itself: it imports no numeric or image library."""
    bad = [
        f"{p.relative_to(PKG)} imports {name}"
        for p in _modules("commands")
        for name in sorted(imports_of(p))
        if _hits(name, STAGE_LIBRARIES)
    ]
    assert not bad, "\n".join(bad)


def test_no_command_module_outside_commands() -> None:
    """The old top-level command modules are gone: the layout shows where commands live."""
    for name in ("process", "merge", "batch", "diff", "export", "export_mcap", "plan", "info", "reports"):
        assert not (PKG / f"{name}.py").exists(), f"{name}.py belongs in commands/"


def test_only_cli_imports_commands() -> None:
    """Library modules never reach up into commands (cli.py is the only caller)."""
    bad = []
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG)
        if rel.parts[0] in ("commands", "cli.py"):
            continue
        bad += [f"{rel} imports {n}" for n in imports_of(p) if _hits(n, ("dynmap_cli.commands",))]
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_violation() -> None:
    """The AST walk finds imports inside functions and relative ones."""
    src = "def f():\n    from dynmap_cli.io import report\n    import yaml\nfrom ..commands import merge\n"
    names = imports_in(src, ["dynmap_cli", "core"])
    assert {"dynmap_cli.io.report", "yaml", "dynmap_cli.commands.merge"} <= names
    assert sum(_hits(n, FORBIDDEN["core"]) for n in names) >= 3
