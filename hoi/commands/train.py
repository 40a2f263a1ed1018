"""``hoi train CORPUS --model KIND --out MODEL``: learn an activity model from labelled data."""

from __future__ import annotations

import argparse
import json
import logging

from hoi.commands._grammar import add_grammar_argument, load_grammar
from hoi.types import MODEL_KINDS

log = logging.getLogger(__name__)

HELP = "train an activity model (hhmm, hybrid, dbn, svm) from a labelled corpus"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("corpus", metavar="CORPUS",
                        help="a feature corpus .npz, or a folder of processed, labelled sessions")
    parser.add_argument("--model", required=True, metavar="KIND",
                        help=f"model kind: {', '.join(MODEL_KINDS)} (ldbn and svm2: deprecated "
                             "spellings of dbn and svm)")
    parser.add_argument("--out", required=True, metavar="MODEL", help="model folder to write")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_grammar_argument(parser, "grammar file the corpus's labels follow (YAML/JSON, docs/grammar.md); "
                                 "default: the grammar stored with the corpus, else the thesis grammar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rich.console import Console

    from hoi.model_store import corpus_grammar, load_corpus, model_kind, save_model, train_model

    kind = model_kind(args.model)
    if kind != args.model:
        log.warning("--model %s is deprecated; use --model %s", args.model, kind)
    con = Console(stderr=True, quiet=args.quiet or args.json)
    with con.status(f"loading {args.corpus}"):
        stored = corpus_grammar(args.corpus) if Path(args.corpus).exists() else None
        grammar = load_grammar(args.grammar, stored)
        seqs = load_corpus(args.corpus, grammar)
    with con.status(f"training {kind} on {len(seqs)} sequences ({sum(len(s) for s in seqs)} frames)"):
        model = train_model(kind, seqs, grammar=grammar, seed=args.seed)
    out = save_model(model, args.out, seqs)
    info = {"ok": True, "model": str(out), "kind": kind, "grammar": grammar.name, **model.info}
    if args.json:
        print(json.dumps(info))
    elif not args.quiet:
        print(f"model written to {out} ({kind}, {model.info['n_sequences']} sequences, "
              f"{model.info['n_frames']} frames)")
    return 0
