"""``rmpdata show DATASET --scenario ID [-o scene.png|scene.gif|scene.html] [--split S] [--predictions P]``."""

from __future__ import annotations

import argparse

from rmpdata.cli.options import EXIT_OK, positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``show`` subcommand."""
    parser = subparsers.add_parser(
        "show",
        help="draw one scenario (map, tracks, split corruption, predictions) as PNG/GIF/HTML",
        description="Draw one scenario: the map (lanes, road lines and edges, crosswalks, stop signs, signal "
        "states at the current step), every track's history (solid) and future (dashed), targets (orange) and "
        "the SDC (black); on a split the observed states over the truth (dropped steps, gaps, id-switch "
        "fragments, noise); with predictions their modes and probabilities. .png is a still at the current "
        "step; .gif and .html animate over the steps (the HTML page is self-contained).",
    )
    parser.add_argument("dataset", help="the dataset (or split) directory")
    parser.add_argument("--scenario", help="the scenario id (default: the first; --list prints them)")
    parser.add_argument(
        "-o", "--out", default=None, help="scene.png, scene.gif or scene.html (default <id>.png)"
    )
    parser.add_argument("--split", help="a split of DATASET: draw its observed states over the truth")
    parser.add_argument("--predictions", help="a predictions Parquet (or submission file): draw its modes")
    parser.add_argument("--max-modes", type=positive_int, default=6, help="modes drawn per track (default 6)")
    parser.add_argument(
        "--focus",
        choices=("all", "targets"),
        default="all",
        help="the view covers every track (all, default) or the targets and the SDC (a closer look)",
    )
    parser.add_argument("--list", action="store_true", help="print the dataset's scenario ids and exit")
    parser.set_defaults(func=_show)


def _show(args: argparse.Namespace) -> int:
    from rmpdata.dataset import open_dataset
    from rmpdata.show import save_scene

    dataset = open_dataset(args.dataset)
    if args.list:
        print("\n".join(dataset.scenario_ids))
        return EXIT_OK
    scenario_id = args.scenario or (dataset.scenario_ids[0] if len(dataset) else None)
    if scenario_id is None:
        from rmpdata.errors import RmpdataError

        raise RmpdataError(f"{args.dataset}: the dataset has no scenarios")
    out = args.out or f"{scenario_id}.png"
    path = save_scene(
        dataset,
        scenario_id,
        out,
        split=args.split,
        predictions=args.predictions,
        max_modes=args.max_modes,
        focus=args.focus,
    )
    print(f"wrote {path}")
    return EXIT_OK
