"""``tas-sb3 report``: regenerate ``docs/results.md`` (and its figures) from the results snapshot.

Example::

    tas-sb3 report --collect    # first refresh results/cells.json from the run folders
    tas-sb3 report              # results/cells.json + results/notes.md -> docs/results.md

The cells and where they come from are listed in ``results/manifest.json`` (see
``tas_sb3.report``).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("report", help="regenerate docs/results.md from results/",
                              description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--results", type=Path, default=Path("results"),
                   help="folder with manifest.json, cells.json and notes.md")
    p.add_argument("--out", type=Path, default=Path("docs/results.md"))
    p.add_argument("--collect", action="store_true",
                   help="first read the run folders of the manifest into cells.json")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tas_sb3.report import collect, render

    snapshot = args.results / "cells.json"
    if args.collect:
        collect(args.results / "manifest.json", snapshot)
    if not snapshot.exists():
        raise SystemExit(f"{snapshot} does not exist: run with --collect first")
    notes = args.results / "notes.md"
    render(snapshot, args.out, args.out.parent / "figures",
           notes.read_text() if notes.exists() else "")
    print(f"wrote {args.out}")
    return 0
