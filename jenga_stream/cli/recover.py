"""``jenga-stream recover BROKEN FIXED``: a killed recording (MCAP or .rrd) made whole."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_recover_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recover",
        help="rewrite a killed/truncated MCAP (or .rrd) into a valid, indexed file",
        description=(
            "Reads every complete record of BROKEN (a file whose writer was killed, cut "
            "short or damaged) and writes them to FIXED as a valid file: MCAP with indexes "
            "and summary; a Rerun .rrd through `rerun rrd optimize`. BROKEN is not changed."
        ),
    )
    p.add_argument("broken", type=Path, help="the damaged MCAP or .rrd")
    p.add_argument("fixed", type=Path, help="where to write the recovered copy")
    p.add_argument("--force", action="store_true", help="replace FIXED if it exists")
    p.set_defaults(func=cmd_recover)


def cmd_recover(args: argparse.Namespace) -> int:
    from jenga_stream.cli.stream import StreamError
    from jenga_stream.recover import RecoverError, recover

    try:
        result = recover(args.broken, args.fixed, force=args.force)
    except RecoverError as exc:
        raise StreamError(str(exc)) from None
    print(result.text())
    return 0
