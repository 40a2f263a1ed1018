"""Dependencies point one way: a test fails on an import that points the wrong way."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("perception", "tracking", "activity", "robot_transfer", "hoi")
ALLOWED = {
    "perception": set(),
    "tracking": {"perception"},
    "activity": set(),
    "robot_transfer": {"activity", "perception"},
    "hoi": {"perception", "tracking", "activity", "robot_transfer"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found & set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_point_one_way(package: str) -> None:
    bad = []
    for f in sorted((ROOT / package).rglob("*.py")):
        wrong = _imports(f) - ALLOWED[package] - {package}
        if wrong:
            bad.append(f"{f.relative_to(ROOT)} imports {sorted(wrong)}")
    assert not bad, "imports against the architecture:\n" + "\n".join(bad)


def test_checker_catches_a_wrong_import(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("import tracking.features\nfrom hoi import cli\n")
    assert _imports(f) - ALLOWED["activity"] == {"tracking", "hoi"}


def test_each_package_has_types_module() -> None:
    for package in ("perception", "tracking", "activity"):
        assert (ROOT / package / "types.py").is_file(), package


def test_broken_command_module_does_not_break_the_cli(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    from hoi import cli

    real = importlib.import_module

    def fake(name: str, *a: object, **k: object):  # type: ignore[no-untyped-def]
        if name == "hoi.commands.info":
            raise ImportError("simulated breakage")
        return real(name, *a, **k)

    monkeypatch.setattr(cli.importlib, "import_module", fake)
    parser = cli.build_parser()
    args = parser.parse_args(["info", "x"])
    with pytest.raises(RuntimeError, match="unavailable.*simulated breakage"):
        args._run(args)
