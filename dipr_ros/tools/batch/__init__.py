"""dipr_batch: many bags and pair sets registered at once on a distributed engine (Dask), one
task per bag or per chunk of pairs (see `cli` for the command line).

inputs       what the names on the command line are: bags, pair sets (paths, globs, list files)
plan         the tasks: one per bag, one per chunk of a pair set; output folders, fingerprints
task         one task on a worker: dipr_replay / dipr_eval in-process, outputs published
cpus         a task's threads and the CPUs it is pinned to
markers      atomic completion: working folders, `done` markers, publishing by rename
sets         a pair set's chunks merged into its dipr_eval report
report       the merged report (JSON and Markdown)
progress     done / running / failed / pending and the ETA on stderr
runner       the driver: resume, tasks kept in flight on an engine, the report at the end
engine       what the runner needs of an engine; InlineEngine (this process, one at a time)
engine_dask  the Dask adapter (a local cluster, or an existing one with --address)
forkserver   the process the local cluster's workers fork from, started early; preload: its warm-up
cli          argument parser and main

Everything but engine_dask imports no engine: the logic is tested without one. Importing this
package imports nothing heavy: `main` starts the workers' forkserver first, so that it loads while
this process imports the rest (the names below are imported when first used).
"""

from __future__ import annotations

import importlib
import sys

_WHERE = {
    "BatchOptions": "runner",
    "Engine": "engine",
    "InlineEngine": "engine",
    "Input": "inputs",
    "Settings": "plan",
    "Task": "plan",
    "build_parser": "cli",
    "expand": "inputs",
    "run_batch": "runner",
    "run_task": "task",
}


def main(argv: list[str] | None = None) -> int:
    """The dipr_batch command line (the console script)."""
    from . import forkserver

    forkserver.start_early(sys.argv[1:] if argv is None else list(argv))
    from .cli import main as cli_main

    return cli_main(argv)


def __getattr__(name: str):
    if name in _WHERE:  # PEP 562: the module is imported on first use
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BatchOptions",
    "Engine",
    "InlineEngine",
    "Input",
    "Settings",
    "Task",
    "build_parser",
    "expand",
    "main",
    "run_batch",
    "run_task",
]
