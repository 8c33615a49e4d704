"""The server process the local cluster's workers fork from (multiprocessing's forkserver), and
its early start.

The server imports the task code and warms it up once (preload); every worker forks from it, so a
worker, a restarted one too, is ready in a fraction of a second instead of importing torch and the
core anew. `start_early` starts the server as the command line begins, so that it loads while the
driver imports the same code (on two cores: side by side instead of one after the other). No engine
is imported here (the Dask adapter asks for the server: engine_dask).
"""

from __future__ import annotations

import multiprocessing

PRELOAD = ["distributed", "dipr_ros.tools.batch.preload"]


def available() -> bool:
    """Whether this platform has the forkserver start method (Linux, macOS)."""
    return "forkserver" in multiprocessing.get_all_start_methods()


def prepare() -> None:
    """Have the forkserver, when it starts, import PRELOAD (no effect once it runs)."""
    multiprocessing.get_context("forkserver").set_forkserver_preload(PRELOAD)


def wanted(argv: list[str]) -> bool:
    """Whether the command line `argv` will start a local Dask cluster (not --engine inline, not
    --address, not --help)."""
    args = set(argv)
    inline = "--engine=inline" in args or any(
        a == "--engine" and b == "inline" for a, b in zip(argv, argv[1:])
    )
    return not inline and not (args & {"-h", "--help"}) and not any(a.startswith("--address") for a in argv)


def start_early(argv: list[str]) -> bool:
    """Start the forkserver now (it loads in the background) when `argv` will want it."""
    if not available() or not wanted(argv):
        return False
    prepare()
    from multiprocessing import forkserver

    forkserver.ensure_running()
    return True
