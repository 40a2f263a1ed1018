"""``hoi train CORPUS --model KIND --out MODEL``: learn an activity model from labelled data."""

from __future__ import annotations

import argparse
import json

from hoi.types import MODEL_KINDS

HELP = "train an activity model (hhmm, hybrid, ldbn, svm2) from a labelled corpus"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("corpus", metavar="CORPUS",
                        help="a feature corpus .npz, or a folder of processed, labelled sessions")
    parser.add_argument("--model", required=True, choices=MODEL_KINDS, help="model kind")
    parser.add_argument("--out", required=True, metavar="MODEL", help="model folder to write")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from hoi.model_store import load_corpus, save_model, train_model

    con = Console(stderr=True, quiet=args.quiet or args.json)
    with con.status(f"loading {args.corpus}"):
        seqs = load_corpus(args.corpus)
    with con.status(f"training {args.model} on {len(seqs)} sequences ({sum(len(s) for s in seqs)} frames)"):
        model = train_model(args.model, seqs, seed=args.seed)
    out = save_model(model, args.out, seqs)
    info = {"ok": True, "model": str(out), "kind": args.model, **model.info}
    if args.json:
        print(json.dumps(info))
    elif not args.quiet:
        print(f"model written to {out} ({args.model}, {model.info['n_sequences']} sequences, "
              f"{model.info['n_frames']} frames)")
    return 0
