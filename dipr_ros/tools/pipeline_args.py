"""The pipeline switches every command line shares, declared once: their choices and help come
from the config's field metadata (dipr_ros.core.config), their values become dotted overrides."""

from __future__ import annotations

import argparse

from ..core.config import config_field
from ..core.config_fields import field_default
from ..core.overrides import overrides_from_switches


def _meta(key: str) -> dict:
    return config_field(key).metadata


def add_pipeline_args(parser: argparse.ArgumentParser, ablations: bool = True) -> None:
    """--matcher --weights --max-iterations --no-classifier [--node-selection] --refine --device
    --threads --set, in a group of their own."""
    g = parser.add_argument_group("pipeline (override the preset)")
    g.add_argument("--matcher", choices=_meta("matcher.name")["choices"], help=_meta("matcher.name")["doc"])
    g.add_argument(
        "--weights", help="checkpoint for --matcher learned (default: the one shipped for the preset)"
    )
    iterations = _meta("pipeline.max_local_iterations")
    g.add_argument(
        "--max-iterations",
        type=int,
        metavar="N",
        help=f"{iterations['doc']} ({iterations['lo']}-{iterations['hi']})",
    )
    g.add_argument("--no-classifier", action="store_true", help="run every local stage")
    if ablations:
        g.add_argument(
            "--node-selection",
            choices=_meta("refined_nodes.method")["choices"],
            help="Refined Nodes ablation",
        )
    g.add_argument(
        "--refine", choices=_meta("pipeline.refine")["choices"], help=_meta("pipeline.refine")["doc"]
    )
    g.add_argument(
        "--device", choices=_meta("pipeline.device")["choices"], help=_meta("pipeline.device")["doc"]
    )
    g.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help=_meta("pipeline.threads")["doc"]
        + f" (default {field_default(config_field('pipeline.threads'))})",
    )
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any config override, e.g. --set lgr.topk=3 (repeatable)",
    )


def overrides_from_args(args: argparse.Namespace) -> dict:
    """Dotted config overrides of the switches `add_pipeline_args` declared (ConfigError on a bad
    --set item)."""
    ov = overrides_from_switches(
        args.matcher,
        args.max_iterations,
        args.no_classifier,
        getattr(args, "node_selection", None),
        args.refine,
        args.device,
        args.set,
        source="--set",
    )
    if args.weights:
        ov["matcher.weights"] = args.weights
    if args.threads is not None:
        ov["pipeline.threads"] = args.threads
    return ov
