"""``hoi report DIR...``: one HTML + Markdown + JSON report over processed sessions."""

from __future__ import annotations

import argparse
import json

HELP = "build one report (HTML, Markdown, JSON, figures) over processed sessions"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dirs", nargs="+", metavar="DIR",
                        help="session folders, their derived/ folders, or folders of sessions")
    parser.add_argument("--out", default="hoi-report", help="report folder (default hoi-report)")
    parser.add_argument("--title", default="hoi report")


def run(args: argparse.Namespace) -> int:
    from hoi.report import build_report

    rep = build_report(args.dirs, args.out, title=args.title)
    if args.json:
        print(json.dumps({"ok": True, "html": str(rep.html), "markdown": str(rep.markdown),
                          "json": str(rep.json), "overall": rep.data.get("overall", {})}, default=str))
    elif not args.quiet:
        print(f"report: {rep.html}")
        for lvl, d in rep.data.get("overall", {}).items():
            print(f"  {lvl.upper()} frame accuracy {100 * d['accuracy']:.1f} %")
    return 0
