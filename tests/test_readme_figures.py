"""The figures in README.md's "Measured numbers" section are the numbers in benchmarks/results.

Convention (HTML comments, invisible on GitHub):

- ``<!-- bench: NAME.json -->`` on its own line names the results file that the references after
  it read (until the next such line or the next ``###`` heading).
- A figure is followed *immediately* by ``<!--@KEY-->``, units after the comment:
  ``38.8<!--@result.us_per_frame_new--> us``. ``KEY`` is a dotted path into the JSON (list
  items by index), optionally ``OTHER.json:`` first to read another file, optionally ``*100`` at
  the end (a fraction shown in %). The printed figure must equal the file's value after the
  rounding shown (as many decimals as printed; ``4e-16`` to one significant digit).
- ``<!-- bench-row: PREFIX -->`` in a table row lets that row's keys start with ``.``:
  ``.offline.adl.accuracy.mean*100`` reads ``PREFIX.offline.adl.accuracy.mean``.
- ``<!--@cited-->`` marks a number quoted from elsewhere (the thesis), not measured by hoi.
- Every data row of every table in the section must reference each number outside its first
  cell, unless the table is preceded in its subsection by ``<!-- bench-stale: REASON -->``
  (a table without a results file behind it, to be rerun or removed).

The parser is checked here on small fixtures that must fail: a wrong number, a missing file, a missing key, an unreferenced number.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SECTION = "## Measured numbers"

_FILE_RE = re.compile(r"<!--\s*bench:\s*(\S+?\.json)\s*-->")
_ROW_RE = re.compile(r"<!--\s*bench-row:\s*(\S+?)\s*-->")
_STALE_RE = re.compile(r"<!--\s*bench-stale:")
_REF_RE = re.compile(r"<!--@([^>]*?)-->")
_ANY_COMMENT_RE = re.compile(r"<!--.*?-->")
# a figure: digits (thousands separators allowed), decimals, exponent; not part of a word
_NUM_RE = re.compile(r"(?<![A-Za-z_\d.@^])(\d{1,3}(?:,\d{3})+|\d+)(\.\d+)?([eE][-+]?\d+)?")


@dataclass(frozen=True)
class Problem:
    line: int
    text: str

    def __str__(self) -> str:
        return f"README line {self.line}: {self.text}"


def measured_section(markdown: str) -> tuple[int, str]:
    """(first line number, text) of the ``## Measured numbers`` section."""
    lines = markdown.splitlines()
    try:
        a = next(i for i, s in enumerate(lines) if s.strip() == SECTION)
    except StopIteration:
        raise AssertionError(f"README: expected a '{SECTION}' section, found none") from None
    b = next((i for i in range(a + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return a + 1, "\n".join(lines[a:b])


def _lookup(doc: Any, key: str) -> Any:
    """``doc`` at the dotted ``key``; a dict key that itself holds dots (``hand.pso``) is matched
    whole, the longest first."""
    cur = doc
    parts = key.split(".")
    i = 0
    while i < len(parts):
        part = parts[i]
        if isinstance(cur, list) and re.fullmatch(r"-?\d+", part):
            cur, i = cur[int(part)], i + 1
            continue
        if isinstance(cur, dict):
            j = next((j for j in range(len(parts), i, -1) if ".".join(parts[i:j]) in cur), None)
            if j is not None:
                cur, i = cur[".".join(parts[i:j])], j
                continue
        raise KeyError(part)
    return cur


def _matches(printed: str, value: float) -> bool:
    """``value`` rounds to ``printed`` at the precision printed."""
    m = _NUM_RE.fullmatch(printed)
    assert m is not None, printed
    mant, dec, exp = m.group(1).replace(",", ""), m.group(2) or "", m.group(3) or ""
    shown = float(mant + dec + exp)
    decimals = len(dec) - 1 if dec else 0
    scale = 10.0 ** (int(exp[1:]) if exp else 0)
    half = 0.5 * 10.0 ** (-decimals) * scale
    return math.isfinite(value) and abs(value - shown) <= half * (1 + 1e-9) + 1e-12 * abs(shown)


def check_section(text: str, results_dir: Path, first_line: int = 1) -> tuple[list[Problem], int]:
    """Problems of a measured section and the number of references checked."""
    problems: list[Problem] = []
    cache: dict[str, Any] = {}
    current: str | None = None
    stale = False
    in_table = False
    n_checked = 0

    def load(name: str, ln: int) -> Any:
        if name not in cache:
            p = results_dir / name
            if not p.is_file():
                problems.append(Problem(ln, f"results file {name} does not exist in {results_dir}"))
                cache[name] = None
            else:
                doc = json.loads(p.read_text())
                commit = (doc.get("provenance") or {}).get("commit", "")
                if not re.fullmatch(r"[0-9a-f]{40}", str(commit)):
                    problems.append(Problem(ln, f"{name}: expected provenance.commit, got {commit!r}"))
                cache[name] = doc
        return cache[name]

    for off, line in enumerate(text.splitlines()):
        ln = first_line + off
        if line.startswith("### "):
            current, stale = None, False
        if (m := _FILE_RE.search(line)) is not None:
            current = m.group(1)
            load(current, ln)
        if _STALE_RE.search(line):
            stale = True
        is_row = line.lstrip().startswith("|")
        if not is_row:
            in_table = False
        row_prefix = m.group(1) if (m := _ROW_RE.search(line)) else None
        comments = [(c.start(), c.end()) for c in _ANY_COMMENT_RE.finditer(line)]

        def in_comment(pos: int, comments: list[tuple[int, int]] = comments) -> bool:
            return any(a <= pos < b for a, b in comments)

        # every reference: the figure right before it must match the file
        for r in _REF_RE.finditer(line):
            ref = r.group(1).strip()
            if ref == "cited":
                continue
            num = None
            for nm in _NUM_RE.finditer(line, 0, r.start()):
                if nm.end() == r.start() and not in_comment(nm.start()):
                    num = nm
            if num is None:
                problems.append(Problem(ln, f"reference <!--@{ref}--> follows no number"))
                continue
            scale = 1.0
            if (sm := re.fullmatch(r"(.*?)\*([\d.eE+-]+)", ref)) is not None:
                ref, scale = sm.group(1), float(sm.group(2))
            fname, key = (ref.split(":", 1) if ":" in ref else (current, ref))
            if key.startswith("."):
                if row_prefix is None:
                    problems.append(Problem(ln, f"relative key {key} in a line without bench-row"))
                    continue
                key = row_prefix + key
            if fname is None:
                problems.append(Problem(ln, f"reference {key}: no results file named before it"))
                continue
            doc = load(fname, ln)
            if doc is None:
                continue
            try:
                value = _lookup(doc, key)
            except (KeyError, IndexError, TypeError):
                problems.append(Problem(ln, f"{fname}: key {key} does not exist"))
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                problems.append(Problem(ln, f"{fname}:{key} is {value!r}, not a number"))
                continue
            n_checked += 1
            if not _matches(num.group(0), float(value) * scale):
                shown_key = f"{key}*{scale:g}" if scale != 1 else key
                problems.append(Problem(ln, f"printed {num.group(0)} but {fname}:{shown_key} = "
                                            f"{float(value) * scale!r}"))
        # completeness of table rows
        if is_row:
            header_or_rule = not in_table or re.fullmatch(r"[\s|:-]+", line) is not None
            in_table = True
            if header_or_rule or stale:
                continue
            cells = line.split("|")
            first_cell_end = len(cells[0]) + 1 + len(cells[1]) + 1 if len(cells) > 2 else 0
            for nm in _NUM_RE.finditer(line):
                if nm.start() < first_cell_end or in_comment(nm.start()):
                    continue
                if "`" in line[:nm.start()] and line[:nm.start()].count("`") % 2 == 1:
                    continue  # inside a code span
                if not _REF_RE.match(line, nm.end()):
                    problems.append(Problem(ln, f"table figure {nm.group(0)} has no <!--@...--> "
                                                "reference (and the table is not bench-stale)"))
    return problems, n_checked


# ---------------------------------------------------------------------------------------------
def test_readme_measured_figures_come_from_results_files() -> None:
    first, text = measured_section((ROOT / "README.md").read_text())
    problems, n = check_section(text, RESULTS, first)
    assert not problems, "\n".join(map(str, problems))
    assert n >= 20, f"expected the measured section's figures to carry references, found {n}"


# ---- the checker itself on fixtures that must fail --------------------------------------------
_GOOD = """## Measured numbers

### A benchmark

<!-- bench: a.json -->
It runs 38.8<!--@result.us--> us a frame (28<!--@result.speedup-->x), thesis 86<!--@cited--> %.

| model | ADL / AP | n |
|---|---|---|
| HHMM 2 <!-- bench-row: result.models.hhmm --> | 79.1<!--@.acc*100--> / 4e-16<!--@.err--> | 101,055<!--@b.json:n--> |

### Stale one

<!-- bench-stale: not rerun -->
| x | y |
|---|---|
| a | 1.5 |
"""


@pytest.fixture()
def results(tmp_path: Path) -> Path:
    prov = {"commit": "0" * 40, "command": ["x"], "seeds": [1]}
    (tmp_path / "a.json").write_text(json.dumps({"provenance": prov, "result": {
        "us": 38.806, "speedup": 27.97, "models": {"hhmm": {"acc": 0.79055, "err": 4.44e-16}}}}))
    (tmp_path / "b.json").write_text(json.dumps({"provenance": prov, "n": 101055}))
    return tmp_path


def _problems(text: str, results: Path) -> list[str]:
    return [p.text for p in check_section(measured_section(text)[1], results)[0]]


def test_checker_accepts_the_good_fixture(results: Path) -> None:
    problems, n = check_section(measured_section(_GOOD)[1], results)
    assert problems == [] and n == 5


@pytest.mark.parametrize("old,new,expect", [
    ("38.8<!--@", "38.9<!--@", "printed 38.9"),                       # wrong number
    ("79.1<!--@", "79.2<!--@", "printed 79.2"),                       # wrong after scaling
    ("38.8<!--@", "38.80<!--@", "printed 38.80"),                     # more precision than true
    ("bench: a.json", "bench: gone.json", "does not exist"),           # missing file
    ("101,055<!--@b.json:n", "101,055<!--@c.json:n", "c.json does not exist"),
    ("result.us-->", "result.ms-->", "key result.ms does not exist"),  # missing key
    (".err-->", ".nope-->", "does not exist"),                         # missing key, row-relative
    (" / 4e-16<!--@.err-->", " / 4e-16", "table figure 4e-16 has no"),  # unreferenced in a row
    ("<!-- bench-stale: not rerun -->\n", "", "table figure 1.5 has no"),  # unmarked table
    ("28<!--@result.speedup-->x", "<!--@result.speedup-->28x", "follows no number"),
])
def test_checker_fails_on_broken_fixtures(results: Path, old: str, new: str, expect: str) -> None:
    assert old in _GOOD
    problems = _problems(_GOOD.replace(old, new), results)
    assert any(expect in p for p in problems), problems


def test_checker_requires_provenance_commit(results: Path) -> None:
    doc = json.loads((results / "b.json").read_text())
    doc["provenance"] = {}
    (results / "b.json").write_text(json.dumps(doc))
    assert any("provenance.commit" in p for p in _problems(_GOOD, results))


def test_rounding_rule() -> None:
    assert _matches("3.70", 3.704) and not _matches("3.70", 3.706)
    assert _matches("0.24", 0.24294) and _matches("317", 316.54) and not _matches("316", 316.54)
    assert _matches("4e-16", 4.44e-16) and not _matches("4e-16", 5.6e-16)
    assert _matches("101,055", 101055) and not _matches("101,055", 101056)


def test_lookup_matches_dict_keys_that_hold_dots() -> None:
    doc = {"stages": {"hand": 3.0, "hand.pso": 2.0}, "rows": [{"a.b": {"c": 1}}]}
    assert _lookup(doc, "stages.hand.pso") == 2.0 and _lookup(doc, "stages.hand") == 3.0
    assert _lookup(doc, "rows.0.a.b.c") == 1
    with pytest.raises(KeyError):
        _lookup(doc, "stages.hand.refine")
