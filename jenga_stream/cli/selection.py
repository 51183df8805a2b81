"""``--selection NAME|FILE``: the selection config a command runs (selection/files.py);
``--pose-gate NAME|FILE``: the poses the ablation rows choose from (evaluation/gates.py)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from jenga_stream.evaluation.gates import PoseGate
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


def add_pose_gate_option(p: argparse.ArgumentParser) -> None:
    from jenga_stream.evaluation.gates import NAMED

    p.add_argument(
        "--pose-gate",
        default=None,
        metavar="NAME|FILE",
        help="the poses inertial only, vision only, the oracle selection and the *_accepted "
        f"rows choose from: {', '.join(NAMED)}, or a YAML / JSON file of PoseGate fields "
        "(min_inliers, max_contradicted, max_unexplained); default: the gate of the preset "
        "the split was generated with (docs/evaluation.md)",
    )


def pose_gate_from_args(
    args: argparse.Namespace, split_dir: Path, error: type[Exception]
) -> tuple[PoseGate, str]:
    """The gate and where it comes from (``gates.resolve_gate``)."""
    from jenga_stream.config_file import ConfigError
    from jenga_stream.evaluation.gates import resolve_gate

    try:
        return resolve_gate(args.pose_gate, split_dir)
    except ConfigError as exc:
        raise error(str(exc)) from None
