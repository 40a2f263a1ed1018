"""``hoi evaluate CORPUS --experiments all --out REPORT_DIR``: the thesis's Chapter 5 experiments.

CORPUS is a folder of labelled sessions (features from ``derived/features.parquet``), a
feature-only corpus written by ``hoi synth corpus --features-only``, a corpus ``.npz``, or the
word ``synthetic`` (the thesis's data set generated in memory by the feature-only fast path).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from hoi.commands._grammar import add_grammar_argument, load_grammar

HELP = "compare the HHMM with its baselines (accuracy, missing data, unseen repetitions, online)"

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("corpus", metavar="CORPUS",
                        help="folder of labelled sessions, a feature corpus (folder or .npz), 'synthetic', "
                             "or 'mobility' (the thesis's Chapters 3-4, simulated; see --setting)")
    parser.add_argument("--experiments", default="all", metavar="LIST",
                        help="'all' or a comma list of main,missing,unseen,online,evolution,louo (default all; louo needs >= 2 users)")
    parser.add_argument("--out", required=True, metavar="REPORT_DIR", help="report folder to write")
    parser.add_argument("--quick", action="store_true",
                        help="fewer random training sets, rates and drop-out levels (a smoke run)")
    parser.add_argument("--seeds", type=int, default=1, metavar="N",
                        help="repeat with N seeds (0..N-1) and report mean +- std (default 1)")
    parser.add_argument("--models", default=None, metavar="LIST",
                        help="models of the main comparison (default all: hhmm,hybrid,hybrid_confusion,hybrid_posterior,dbn,svm,flat_hmm)")
    parser.add_argument("--train-sets", type=int, default=None, metavar="N",
                        help="random training sets per rate in the missing-data experiment (default 10; 2 with --quick)")
    parser.add_argument("--no-rate-adapt", action="store_true",
                        help="do not convert learned durations to the test rate in the missing-data experiment")
    parser.add_argument("--repetitions", type=int, default=4,
                        help="with 'synthetic': repetitions per (activity, object) (default 4)")
    parser.add_argument("--corpus-seed", type=int, default=0, help="with 'synthetic': corpus seed (default 0)")
    parser.add_argument("--activities", default=None, metavar="LIST",
                        help="with 'synthetic': comma list of activities (default all)")
    add_grammar_argument(parser, "grammar file (YAML/JSON, docs/grammar.md): of the corpus's labels, or "
                                 "what 'synthetic' generates; default: the grammar stored with the corpus, "
                                 "else the thesis grammar")
    parser.add_argument("--no-cache", action="store_true",
                        help="do not keep finished work units under REPORT_DIR/.cache (no resume)")
    from hoi.commands.evaluate_mobility import add_mobility_arguments

    add_mobility_arguments(parser)


def _parse_list(text: str | None, allowed: tuple[str, ...], what: str,
                aliases: dict[str, str] | None = None) -> tuple[str, ...] | None:
    if text is None:
        return None
    items = tuple(t.strip() for t in text.split(",") if t.strip())
    aliases = aliases or {}
    old = [t for t in items if t in aliases]
    if old:  # deprecated spellings (activity.baselines.MODEL_ALIASES)
        log.warning("--%s: %s deprecated; use %s", what, ", ".join(old), ", ".join(aliases[t] for t in old))
        items = tuple(aliases.get(t, t) for t in items)
    if items == ("all",):
        return allowed
    bad = [t for t in items if t not in allowed]
    if bad or not items:
        raise ValueError(f"--{what}: expected 'all' or a comma list of {','.join(allowed)}, got {text!r}")
    return items


def load_evaluation_corpus(spec: str, *, repetitions: int = 4, seed: int = 0,
                           activities: tuple[str, ...] | None = None, grammar: Any = None) -> list:
    """The labelled sequences of CORPUS (see the module docstring), labelled with ``grammar``
    (default: the thesis grammar for 'synthetic'; the corpus's stored grammar, else the thesis's)."""
    from activity.grammar import Grammar

    if spec == "synthetic":
        from hoi.synth import synth_feature_corpus

        return synth_feature_corpus(grammar or Grammar.thesis(), repetitions=repetitions, seed=seed,
                                    activities=list(activities) if activities else None)
    from hoi.model_store import load_corpus

    return load_corpus(Path(spec), grammar)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from activity.baselines import MODEL_ALIASES, MODEL_NAMES
    from activity.experiments import EXPERIMENTS, ExperimentConfig, run_experiments
    from activity.report import write_report

    if args.corpus == "mobility":
        from hoi.commands.evaluate_mobility import run_mobility

        return run_mobility(args)
    from hoi.commands.evaluate_mobility import refuse_mobility_options

    refuse_mobility_options(args)
    experiments = _parse_list(args.experiments, EXPERIMENTS, "experiments") or EXPERIMENTS
    models = _parse_list(args.models, MODEL_NAMES, "models", MODEL_ALIASES)
    if args.seeds < 1:
        raise ValueError(f"--seeds: expected N >= 1, got {args.seeds}")
    activities = None
    if args.activities:
        activities = tuple(a.strip() for a in args.activities.split(",") if a.strip())
    quiet = args.quiet or args.json
    con = Console(stderr=True, quiet=quiet)
    with con.status(f"loading corpus {args.corpus}"):
        stored = None
        if args.corpus != "synthetic" and Path(args.corpus).exists():
            from hoi.model_store import corpus_grammar

            stored = corpus_grammar(args.corpus)
        grammar = load_grammar(args.grammar, stored)
        seqs = load_evaluation_corpus(args.corpus, repetitions=args.repetitions, seed=args.corpus_seed,
                                      activities=activities, grammar=grammar)
    if not seqs:
        raise ValueError(f"{args.corpus}: expected labelled sequences, found none")
    kw: dict = {"experiments": experiments, "seeds": tuple(range(args.seeds)),
                "rate_adapt": not args.no_rate_adapt}
    if models:
        kw["models"] = models
    if args.train_sets is not None:
        kw["n_train_sets"] = args.train_sets
    cfg = ExperimentConfig.quick(**kw) if args.quick else ExperimentConfig(**kw)
    out = Path(args.out)
    con.print(f"evaluating {len(seqs)} sequences ({sum(len(s) for s in seqs)} frames): "
              f"{', '.join(experiments)}")
    result = run_experiments(seqs, grammar, cfg, progress=not quiet,
                             cache_dir=None if args.no_cache else out / ".cache")
    result["corpus"]["source"] = str(args.corpus)
    written = write_report(result, out)
    info = {"ok": True, "report": str(out / "report.md"), "json": str(out / "report.json"),
            "n_figures": len(written["figures"]), "experiments": list(experiments)}
    main = result["experiments"].get("main")
    if main:
        info["main"] = {m: {"adl": main["summary"][m]["adl"]["accuracy"]["mean"],
                            "ap": main["summary"][m]["ap"]["accuracy"]["mean"]} for m in main["models"]}
    if args.json:
        print(json.dumps(info))
    elif not args.quiet:
        print(f"report written to {out / 'report.md'} (+ report.html, report.json, "
              f"{len(written['figures'])} figures)")
        if main:
            for m, v in info["main"].items():
                print(f"  {m:18s} ADL {100 * v['adl']:5.1f} %   AP {100 * v['ap']:5.1f} %")
    return 0
