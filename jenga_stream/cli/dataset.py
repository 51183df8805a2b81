"""``generate`` and ``preview``: the synthetic benchmark."""

from __future__ import annotations

import argparse
from pathlib import Path

from jenga_stream.cli.errors import UserError


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected i/N such as 0/4, got {text!r}") from None
    return i, n


def _add_generate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="render a split of the synthetic stacked-brick benchmark")
    p.add_argument("--out", type=Path, required=True, help="dataset root (BOP layout)")
    p.add_argument("--split", choices=("train", "val", "test"), required=True)
    p.add_argument("--images", type=int, required=True, help="images in the whole split")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shard", type=_shard, default=(0, 1), help="i/N: this machine's part")
    p.add_argument("--workers", type=int, default=1, help="rendering processes")
    p.add_argument(
        "--views-per-scene", type=int, default=None, help="images per stack (default 10)"
    )
    p.add_argument(
        "--preset",
        default="default",
        help="a named description of the scenes: default, or paper (as hard as the paper's; "
        "docs/dataset.md)",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="YAML or JSON overrides of any generator setting, on top of the preset "
        "(docs/dataset.md, 'Describing a cell')",
    )
    p.add_argument(
        "--object-size-mm",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="a cuboid other than the NF brick",
    )
    p.add_argument(
        "--object-mesh", type=Path, default=None, help="a PLY/OBJ mesh in millimetres as the object"
    )
    p.add_argument("--preview", type=Path, default=None, help="also write a contact sheet PNG")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_generate)

    q = sub.add_parser("preview", help="contact sheet of a generated split")
    q.add_argument("--data", type=Path, required=True)
    q.add_argument("--split", default="test")
    q.add_argument("--out", type=Path, required=True, help="PNG to write")
    q.add_argument("--count", type=int, default=8)
    q.set_defaults(func=_cmd_preview)


def _cmd_generate(args: argparse.Namespace) -> int:
    from jenga_stream.dataset.generate import GenerateJob, generate
    from jenga_stream.dataset.preview import write_contact_sheet
    from jenga_stream.objects import cuboid_model, load_mesh_model
    from jenga_stream.synth.config import GeneratorConfig
    from jenga_stream.synth.overrides import apply_overrides, load_overrides, merge
    from jenga_stream.synth.presets import preset

    if args.object_size_mm is not None and args.object_mesh is not None:
        raise UserError("give --object-size-mm or --object-mesh, not both")
    if args.object_mesh is not None:
        model = load_mesh_model(args.object_mesh)
    elif args.object_size_mm is not None:
        if min(args.object_size_mm) <= 10:
            raise UserError(f"--object-size-mm {args.object_size_mm}: sides must exceed 10 mm")
        model = cuboid_model(tuple(s / 1000.0 for s in args.object_size_mm), name="cuboid")
    else:
        model = cuboid_model()
    if args.views_per_scene is not None and args.views_per_scene < 1:
        raise UserError("--views-per-scene must be at least 1")
    overrides = {}
    try:
        if args.config is not None:  # its errors name the file
            overrides = load_overrides(args.config)
        if args.views_per_scene is not None:
            overrides = merge(overrides, {"camera": {"views_per_scene": args.views_per_scene}})
        base = preset(args.preset)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:  # a ConfigError names the key
        config = apply_overrides(GeneratorConfig(), merge(base, overrides))
    except ValueError as exc:
        raise UserError(f"{args.config or '--preset ' + args.preset}: {exc}") from None
    try:
        job = GenerateJob(
            out=args.out,
            split=args.split,
            images=args.images,
            seed=args.seed,
            shard=args.shard,
            workers=args.workers,
            config=config,
            object_source=dict(model.source),
            preset=args.preset,
            overrides=overrides,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    summary = generate(job, progress=not args.no_progress)
    rate = summary.images / summary.seconds if summary.seconds > 0 else float("nan")
    print(
        f"wrote {summary.images} images in {summary.scenes} scenes to {args.out / args.split} "
        f"({rate:.2f} images/s; {summary.skipped_scenes} complete scenes skipped)"
    )
    if args.preview is not None:
        print(f"contact sheet: {write_contact_sheet(args.out / args.split, args.preview)}")
    return 0


def _cmd_preview(args: argparse.Namespace) -> int:
    from jenga_stream.dataset.preview import write_contact_sheet

    split_dir = args.data / args.split
    if not split_dir.is_dir():
        raise UserError(f"{split_dir} does not exist; generate it first")
    print(f"contact sheet: {write_contact_sheet(split_dir, args.out, count=args.count)}")
    return 0


def add_dataset_commands(sub: argparse._SubParsersAction) -> None:
    _add_generate(sub)
