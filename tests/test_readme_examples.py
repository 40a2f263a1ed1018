"""The README's Python examples run as written.

Every fenced ```python block of README.md is executed in order, in one namespace, in a
temporary working directory. Blocks that use ``hoi-demo/`` get the output of
``hoi demo --quick --out hoi-demo`` made first (the README tells users to run the demo before
the API example). A block preceded by the line ``<!-- not-tested -->`` is skipped.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
_BLOCK = re.compile(r"(<!-- not-tested -->\s*)?```python\n(.*?)```", re.S)


def python_blocks(text: str) -> list[str]:
    return [code for skip, code in _BLOCK.findall(text) if not skip]


def test_block_extraction():
    text = "x\n```python\na = 1\n```\n<!-- not-tested -->\n```python\nb = 2\n```\n```bash\nls\n```\n"
    assert python_blocks(text) == ["a = 1\n"]


def test_readme_python_examples_run(tmp_path, monkeypatch, request):
    if not README.is_file():
        pytest.skip("no README.md")
    blocks = python_blocks(README.read_text())
    if not blocks:
        pytest.skip("README.md has no python examples yet")
    monkeypatch.chdir(tmp_path)
    if any("hoi-demo" in b for b in blocks):
        # the output of `hoi demo --quick --out hoi-demo`: a copy of the session's one run
        # (tests/conftest.py `demo_quick`; copytree keeps modification times)
        import shutil

        demo_out, code, _ = request.getfixturevalue("demo_quick")
        assert code == 0
        shutil.copytree(demo_out, tmp_path / "hoi-demo")
    demo_track = tmp_path / "hoi-demo" / "sessions" / "demo_session" / "derived" / "track.npz"
    before = demo_track.stat().st_mtime_ns if demo_track.is_file() else None
    ns: dict[str, object] = {"__name__": "__readme__"}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"README.md python block {i + 1}", "exec"), ns)  # noqa: S102
        except Exception as exc:  # noqa: BLE001 - re-raised with the block number
            raise AssertionError(f"README python block {i + 1} failed: {type(exc).__name__}: {exc}\n{code}") from exc
    if before is not None:  # issue 14: the API example reuses the demo's track, never replaces it
        assert demo_track.stat().st_mtime_ns == before, "README example retracked the demo session"
