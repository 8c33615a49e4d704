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
cli          argument parser and main

Everything but engine_dask imports no engine: the logic is tested without one.
"""

from .cli import build_parser, main
from .engine import Engine, InlineEngine
from .inputs import Input, expand
from .plan import Settings, Task, plan
from .runner import BatchOptions, run_batch
from .task import run_task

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
    "plan",
    "run_batch",
    "run_task",
]
