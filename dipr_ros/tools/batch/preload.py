"""What a worker process of a local cluster has before its first task. The forkserver the workers
fork from imports this module once (forkserver.PRELOAD): the task code is imported and the first
calls of a registration are made (a throwaway warm-up drive loads the compiled loops and touches
torch's kernels), so that every worker, a restarted one too, starts as warm as a process that has
replayed a bag already. One thread, as the tasks run; no state a task sees is changed."""

from __future__ import annotations

from ...core.pipeline import DiprPipeline
from ...core.warm_up import warm_up
from .task import run_task

WARM_UP_S = warm_up(DiprPipeline("kitti", {"pipeline.threads": 1}))

__all__ = ["WARM_UP_S", "run_task"]
