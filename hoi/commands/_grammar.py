"""The ``--grammar PATH`` option of ``hoi synth``, ``train``, ``evaluate`` and ``infer``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

GRAMMAR_HELP = ("grammar file (YAML or JSON, see docs/grammar.md); default: the thesis grammar, or the "
                "grammar stored with the corpus or model")


def add_grammar_argument(parser: argparse.ArgumentParser, help: str = GRAMMAR_HELP) -> None:  # noqa: A002
    parser.add_argument("--grammar", metavar="PATH", default=None, help=help)


def load_grammar(path: str | Path | None, stored: Any = None) -> Any:
    """The grammar of ``--grammar PATH``; without it ``stored`` (a corpus's or model's), else the
    thesis grammar. A grammar file that cannot be read or is invalid is a GrammarError."""
    from activity.grammar import Grammar

    if path:
        return Grammar.load(path)
    return stored if stored is not None else Grammar.thesis()
