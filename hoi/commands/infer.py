"""``hoi infer SESSION --model MODEL``: ADLs and APs of a processed session -> labels.json.

It runs the cached stages of ``hoi process`` up to ``infer`` with the configuration recorded in
``derived/process.json`` (tracker budget, chunking, table mode, ...; :mod:`hoi.recorded`), so a
session processed with ``--budget 8x4`` is not retracked at the default; it uses the same one
calibration (``derived/calibration.json``; :mod:`hoi.calibration`) and reports its source.
"""

from __future__ import annotations

import argparse
import json

from hoi.commands._grammar import add_grammar_argument

HELP = "infer activities and primitives of a session (writes derived/labels.json)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION", help="session folder or bag file")
    parser.add_argument("--model", required=True, metavar="MODEL", help="model folder from `hoi train`")
    parser.add_argument("--out", help="artifact root used with `hoi process --out`")
    add_grammar_argument(parser, "grammar file (YAML/JSON) the model must have been trained with; default: "
                                 "the model's own grammar (stored in the model folder). Session labels "
                                 "(labels.csv) outside it are an error naming them")


def run(args: argparse.Namespace) -> int:
    from hoi.commands.process import exit_code
    from hoi.pipeline import process_session
    from hoi.recorded import config_with_record

    # The same cached stages as `hoi process`, with the configuration the session was processed
    # with (derived/process.json): earlier stages are reused when up to date, never retracked
    # at the defaults.
    if args.grammar:
        from activity.grammar import Grammar
        from hoi.model_store import model_grammar

        model_grammar(args.model).check_same(Grammar.load(args.grammar), source=f"--grammar {args.grammar}")
    config = config_with_record(args.session, model=args.model, out=args.out, until="infer")
    res = process_session(args.session, config, raise_on_error=True)
    summary = res.summary()
    code = exit_code([summary])
    rec = res.stage("infer")
    if args.json:
        print(json.dumps({"ok": code == 0, "exit_code": code, **summary}))
    elif not args.quiet:
        if res.labels is None:
            print(f"no labels: infer {rec.status}: {rec.reason}")
        else:
            lab = res.labels
            print(f"labels written to {rec.outputs[0]} ({len(lab)} frames, "
                  f"{len(lab.segments_adl)} ADL and {len(lab.segments_ap)} AP segments; "
                  f"table from {res.calibration_source})")
            for s, e, name in lab.segments_adl:
                print(f"  frames {s:6d}-{e:6d}  {name}")
    return code
