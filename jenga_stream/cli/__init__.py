"""The ``jenga-stream`` command line. Thin: parse, build a job, call the library.

One module per command group: :mod:`.dataset` (generate, preview), :mod:`.evaluation`
(evaluate, predict, sweep, evaluate-pose, evaluate-detector), :mod:`.train`,
:mod:`.stream` (replay, live, record), :mod:`.recover`, :mod:`.runtime` (the runtime
options every network command takes, and export). Each imports its library code when
the command runs, so ``--help`` and the cheap commands start fast.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

# Before torch/OpenMP load anywhere: busy-waiting threads cost 5-7x on 2 cores.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


from jenga_stream.cli.dataset import add_dataset_commands  # these import nothing heavy
from jenga_stream.cli.errors import UserError
from jenga_stream.cli.evaluation import add_evaluation_commands
from jenga_stream.cli.recover import add_recover_command
from jenga_stream.cli.runtime import add_export_command, cmd_export
from jenga_stream.cli.stream import StreamError, add_stream_commands
from jenga_stream.cli.train import add_train_commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jenga-stream", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_dataset_commands(sub)
    add_evaluation_commands(sub)
    add_train_commands(sub)
    add_stream_commands(sub)
    add_recover_command(sub)
    add_export_command(sub, lambda args: cmd_export(args, UserError))
    return parser


def _one_line(text: str) -> str:
    """A multi-line message (e.g. a list of topics) as the one line an error gets."""
    parts = [p.strip() for p in text.splitlines() if p.strip()]
    out = parts[0] if parts else ""
    for p in parts[1:]:
        out += (" " if out.endswith((":", ".")) else "; ") + p
    return out


def _warning_line(message: Warning | str, category: type[Warning], *_: object, **__: object) -> str:
    return f"jenga-stream: warning: {message}\n"


def main(argv: Sequence[str] | None = None) -> int:
    import warnings

    warnings.formatwarning = _warning_line  # one line on stderr, no source excerpt
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (UserError, StreamError, FileExistsError, FileNotFoundError) as exc:
        print(f"jenga-stream {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"jenga-stream {args.command}: interrupted; complete scenes are kept", file=sys.stderr
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
