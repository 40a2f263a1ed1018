"""``hoi evaluate mobility --setting walker-map|walker-motion|wheelchair-motion --out DIR``.

The thesis's mobility comparisons (Chapters 3 and 4) on a simulated corpus of
:mod:`activity.datasets`: HHMM (supervised, eq. 4.6 and 4.5), unsupervised EM (from the
supervised fit, and from the grammar with a labelled seed), the layered DBN, the HHMM/SVM hybrid
and the 2-stage SVM, offline and online, leave-one-user-out, with the thesis's figures (on its
data) printed beside ours. See :func:`activity.datasets.evaluation.run_mobility_comparison`.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def add_mobility_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hoi evaluate mobility`` (ignored for other corpora)."""
    from activity.datasets.evaluation import SETTINGS

    g = parser.add_argument_group("hoi evaluate mobility (CORPUS = 'mobility')")
    g.add_argument("--setting", choices=(*SETTINGS, "all"), default=None,
                   help="simulated mobility setting (the thesis's Chapter 3 map, Chapter 4 walker / wheelchair); "
                        "'all': the three, one report each in OUT/<setting>/")
    g.add_argument("--seed", type=int, default=None, help="simulator seed of 'mobility' (default 11)")
    g.add_argument("--users", type=int, default=None, help="'mobility': users (leave one out; default 3)")
    g.add_argument("--days", type=int, default=None, help="'mobility': days per user (default 3)")
    g.add_argument("--em-iter", type=int, default=None, help="'mobility': EM iterations (default 10)")
    g.add_argument("--protocol", choices=("louo", "half"), default=None,
                   help="'mobility': folds: leave one user out (default), or 'half': the thesis's two equal "
                        "sets (every user's days split in two halves, both ways)")
    g.add_argument("--trips", type=int, nargs=2, metavar=("MIN", "MAX"), default=None,
                   help="'mobility': trips per simulated day (default 3 5; 1 1: one trip per sequence)")
    g.add_argument("--start-location", default=None,
                   help="'mobility': where each sequence starts (default BED; 'any': the first trip is any "
                        "route of the map)")


MOBILITY_DEFAULTS = {"setting": None, "seed": 11, "users": 3, "days": 3, "em_iter": 10, "protocol": "louo",
                     "trips": (3, 5), "start_location": "BED"}


def refuse_mobility_options(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` (exit 2) naming any mobility-only option given for another corpus.

    ``--seed`` in particular would otherwise be taken silently (it used to abbreviate ``--seeds``).
    """
    given = [f"--{k.replace('_', '-')}" for k in MOBILITY_DEFAULTS if getattr(args, k, None) is not None]
    if given:
        raise ValueError(f"hoi evaluate: {', '.join(given)} apply to CORPUS 'mobility' only "
                         f"(got CORPUS {args.corpus!r}; the number of corpus seeds is --seeds)")


def _fill_defaults(args: argparse.Namespace) -> None:
    for k, v in MOBILITY_DEFAULTS.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)


def run_mobility(args: argparse.Namespace) -> int:
    """Run the comparison and write the report (report.json / .md / .html + figures)."""
    _fill_defaults(args)
    from activity.datasets.evaluation import (
        MOBILITY_MODELS,
        SETTINGS,
        run_mobility_comparison,
        write_mobility_report,
    )

    if args.setting is None:
        raise ValueError("hoi evaluate mobility: expected --setting walker-map|walker-motion|wheelchair-motion|all")
    models = MOBILITY_MODELS
    if args.models:
        models = tuple(t.strip() for t in args.models.split(",") if t.strip())
        if models == ("all",):
            models = MOBILITY_MODELS
        bad = [m for m in models if m not in MOBILITY_MODELS]
        if bad or not models:
            raise ValueError(f"--models: expected 'all' or a comma list of {','.join(MOBILITY_MODELS)}, "
                             f"got {args.models!r}")
    settings = SETTINGS if args.setting == "all" else (args.setting,)
    summary: dict = {}
    for setting in settings:
        result = run_mobility_comparison(setting, random_state=args.seed, n_users=args.users,
                                         n_days=args.days, models=models, em_iter=args.em_iter,
                                         protocol=args.protocol, trips_per_day=tuple(args.trips),
                                         start_location=None if args.start_location == "any" else args.start_location)
        out = Path(args.out) / setting if args.setting == "all" else Path(args.out)
        written = write_mobility_report(result, out)
        summary[setting] = {"report": str(out / "report.md"), "json": str(out / "report.json"),
                            "n_figures": len(written["figures"]), "accuracy": result["accuracy"],
                            "wall_s": result["wall_s"]}
        if not args.json and not args.quiet:
            print(f"{setting}: report written to {out / 'report.md'} (+ report.html, report.json, "
                  f"{len(written['figures'])} figures)")
            for m, v in result["accuracy"].items():
                print(f"  {m:16s} offline ADL {v['offline']['adl']:5.1f} %  AP {v['offline']['ap']:5.1f} %   "
                      f"online ADL {v['online']['adl']:5.1f} %  AP {v['online']['ap']:5.1f} %")
    if args.json:
        common = {"ok": True, "seed": args.seed, "protocol": args.protocol}
        if args.setting == "all":
            print(json.dumps(common | {"setting": "all", "settings": summary}))
        else:
            print(json.dumps(common | {"setting": args.setting} | summary[args.setting]))
    return 0
