"""dipr_batch: register many bags and pair sets at once, on a Dask cluster.

Each bag is one task (dipr_replay of it, in-process on a worker: a consecutive replay is
sequential within its bag), each chunk of a pair set one task (dipr_eval of those pairs). Tasks run
on a local cluster of single-threaded worker processes, one per CPU, or on an existing Dask
cluster (--address), each task pinned to a CPU of its own. Outputs in --out:

  <bag>/          the replay outputs, as dipr_replay writes them (poses, bag/, pairs.jsonl,
                  summary.json, ...), and its `done` marker
  <pair set>/     eval.json (the dipr_eval report of the set), chunks/ (each chunk's rows)
  report.json     every input: status, RR, RPE, ATE, time, failures, tries, error; the totals
  report.md       the same as a Markdown table

Every output is written into a working folder and renamed into place with its `done` marker, so a
killed run keeps only complete outputs; --resume skips them and runs the rest.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ...core.errors import DiprError
from ...core.pipeline import DiprPipeline
from ..pipeline_args import add_pipeline_args, overrides_from_args
from ..replay.cli import add_replay_options, options_from_args
from ..replay.options import ReplayOptions, check_options
from .engine import InlineEngine
from .inputs import BAG, expand
from .plan import Settings
from .report import REPORT_JSON, REPORT_MD, markdown
from .runner import BatchOptions, run_batch

ENGINES = ("dask", "inline")
_REPLAY_PRESET = next(f.default for f in dataclasses.fields(ReplayOptions) if f.name == "preset")


def _count(text: str, least: int = 1) -> int:
    value = int(text)
    if value < least:
        raise argparse.ArgumentTypeError(f"expected a whole number >= {least}, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dipr_batch",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split("\n\n")[1].split(" Outputs in --out:")[0],
        epilog="Outputs in --out:"
        + __doc__.split("Outputs in --out:")[1].split("Every output")[0].rstrip()
        + "\n\nExit status: 0 every input complete, 1 some input failed or is partial / empty "
        "(report.json says which and why), 2 unusable arguments or no inputs, or the engine could "
        "not start, 130 interrupted (the report holds what finished).",
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="bags (folder or .db3 / .mcap), pair sets (pairs.json or its folder), sim:lidar:N[:SEED], "
        "glob patterns (quoted: 'bags/*'), list files (.txt / .list / .lst: one input a line)",
    )
    b = p.add_argument_group("batch")
    b.add_argument(
        "--out", type=Path, default=Path("dipr_batch"), help="output folder (default ./dipr_batch)"
    )
    b.add_argument("--resume", action="store_true", help="keep the complete outputs in --out, run the rest")
    b.add_argument("--overwrite", action="store_true", help="run every input again, replacing its outputs")
    b.add_argument(
        "--engine", choices=ENGINES, default="dask", help="dask (default) or inline (this process)"
    )
    b.add_argument("--address", help="an existing Dask scheduler (tcp://HOST:8786); default a local cluster")
    b.add_argument(
        "--workers", type=_count, help="local cluster: worker processes (default CPUs / --threads)"
    )
    b.add_argument("--chunk-size", type=_count, default=10, help="pairs of a pair set per task (default 10)")
    b.add_argument(
        "--max-retries",
        type=lambda t: _count(t, 0),
        default=2,
        help="local cluster: runs again of a task whose worker died (default 2)",
    )
    b.add_argument("--no-pin", action="store_true", help="do not pin each task to a CPU of its own")
    b.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    t = p.add_argument_group("registration (dipr_replay for bags, dipr_eval for pair sets)")
    t.add_argument(
        "--preset",
        help=f"preset name or YAML path (default: {_REPLAY_PRESET} for bags, by benchmark for pair sets)",
    )
    t.add_argument("--repeat", type=_count, default=1, help="pair sets: runs per pair (median time)")
    add_pipeline_args(p)
    r = p.add_argument_group("replay (bags; as dipr_replay)")
    add_replay_options(r, topic_required=False, shared=False)
    return p


def settings_from_args(args, bags: int) -> Settings:
    """The tasks' settings; DiprError naming the switch when they cannot work (checked here once,
    so that a bad option fails the run at once rather than every task)."""
    ov = overrides_from_args(args)
    threads = ov.setdefault("pipeline.threads", 1)
    if threads < 1:
        raise DiprError(
            f"--threads {threads}: dipr_batch runs each task with a fixed number of threads (>= 1)"
        )
    replay = None
    if bags:
        if not args.topic:
            raise DiprError(
                f"--topic is needed: {bags} input(s) are bags (the PointCloud2 topic to register)"
            )
        ns = argparse.Namespace(**vars(args))
        ns.bag, ns.out, ns.no_progress, ns.progress, ns.overwrite = Path("."), Path("."), True, False, False
        ns.preset = args.preset or _REPLAY_PRESET
        replay = dataclasses.replace(options_from_args(ns), overrides=ov)
        check_options(replay)
    DiprPipeline(args.preset or _REPLAY_PRESET, ov)  # unknown keys, ranges, a missing checkpoint
    return Settings(
        replay=replay,
        preset=args.preset,
        overrides=ov,
        repeat=args.repeat,
        threads=threads,
        pin=not args.no_pin,
    )


def engine_factory(args, threads: int):
    """The engine the arguments name, started when the runner first needs it."""
    if args.engine == "inline":
        return InlineEngine
    from .engine_dask import DaskEngine

    return lambda: DaskEngine(args.address, args.workers, threads, args.max_retries)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.resume and args.overwrite:
            raise DiprError("--resume keeps complete outputs and --overwrite replaces them: pass one")
        bags = sum(i.kind == BAG for i in expand(args.inputs).inputs)
        settings = settings_from_args(args, bags)
        opts = BatchOptions(
            names=args.inputs,
            out=args.out,
            settings=settings,
            chunk_size=args.chunk_size,
            resume=args.resume,
            overwrite=args.overwrite,
            progress=not args.no_progress,
        )
        report = run_batch(opts, engine_factory(args, settings.threads))
    except KeyboardInterrupt:
        print(f"dipr_batch: interrupted; {args.out}/{REPORT_JSON} holds what finished", file=sys.stderr)
        return 130
    except (DiprError, ValueError, OSError) as exc:
        print(f"dipr_batch: error: {exc}", file=sys.stderr)
        return 2
    print(markdown(report), end="")
    print(f"wrote {args.out}/{REPORT_JSON}, {REPORT_MD} and the outputs of {len(report['inputs'])} input(s)")
    return 0 if all(e["status"] == "complete" for e in report["inputs"]) else 1
