"""``--selection NAME|FILE``: the selection config a command runs (selection/files.py)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from jenga_stream.selection.select import SelectionConfig


def add_selection_option(p: argparse.ArgumentParser, what: str = "the selection to run") -> None:
    from jenga_stream.selection.files import NAMED

    p.add_argument(
        "--selection",
        default="default",
        metavar="NAME|FILE",
        help=f"{what}: {', '.join(NAMED)}, or a YAML / JSON file of SelectionConfig fields "
        "(a sweep's best.json too); default: the shipped default (docs/benchmark.md)",
    )


def selection_from_args(args: argparse.Namespace, error: type[Exception]) -> SelectionConfig:
    from jenga_stream.config_file import ConfigError
    from jenga_stream.selection.files import load_selection

    try:
        return load_selection(args.selection)
    except ConfigError as exc:
        raise error(str(exc)) from None
