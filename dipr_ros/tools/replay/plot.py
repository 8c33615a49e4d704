"""trajectory.png: what a replay did, in three panels: the x-y trajectory (top view) against the
ground truth when there is one (aligned as the ATE), the position error over time, and the exit
stage of every registration over time (matplotlib, a pinned dependency)."""

from __future__ import annotations

import io

import numpy as np

from ...io import trajectory as traj

PLOT_FILE = "trajectory.png"
FAILED = "failed"


def plot_trajectory(
    poses: list, plot_data: tuple | None, align: str, title: str, rows: list[dict] | None = None
) -> tuple[bytes | None, str]:
    """(PNG, '') of the replay's plot, or (None, why there is none).

    poses: [(stamp ns, odom_T_sensor)] as written; plot_data: (estimate, ground truth, alignment)
    relative to the first pose, from the ground-truth metrics (None without ground truth); rows:
    the registrations (stamp s, success, exit_stage) of pairs.jsonl.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None, "no trajectory plot: matplotlib is not installed"
    try:
        fig, (top, err, stages) = plt.subplots(1, 3, figsize=(15, 5))
        t0 = poses[0][0] / 1e9 if poses else 0.0
        _top_view(top, poses, plot_data, align)
        _error_over_time(err, poses, plot_data, t0)
        _stages_over_time(stages, rows or [], t0)
        fig.suptitle(title)
        fig.tight_layout()
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=80)
        plt.close(fig)
        return png.getvalue(), ""
    except Exception as exc:  # a plot must never lose the other outputs
        return None, f"no trajectory plot: {exc}"


def _top_view(ax, poses: list, plot_data: tuple | None, align: str) -> None:
    if plot_data is not None:
        est_rel, ref_rel, S = plot_data
        p = est_rel[:, :3, 3] @ S[:3, :3].T + S[:3, 3]  # (N, 3) aligned estimate
        ax.plot(ref_rel[:, 0, 3], ref_rel[:, 1, 3], "k--", label="ground truth")
        ax.plot(p[:, 0], p[:, 1], "b-", label=f"DIPR ({align}-aligned)")
    else:
        est = traj.relative_to_first([T for _, T in poses])  # (N, 4, 4)
        ax.plot(est[:, 0, 3], est[:, 1, 3], "b-", label="DIPR")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("trajectory (top view)")
    ax.legend()


def _error_over_time(ax, poses: list, plot_data: tuple | None, t0: float) -> None:
    ax.set_xlabel("time [s]")
    ax.set_title("position error against the ground truth")
    if plot_data is None or len(plot_data[0]) != len(poses):
        ax.text(0.5, 0.5, "no ground truth", ha="center", va="center", transform=ax.transAxes)
        return
    est_rel, ref_rel, S = plot_data
    p = est_rel[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    error = np.linalg.norm(p - ref_rel[:, :3, 3], axis=1)  # (N,) m
    ax.plot([s / 1e9 - t0 for s, _ in poses], error, "r-")
    ax.set_ylabel("|t_est - t_gt| [m] (ATE alignment)")


def _stages_over_time(ax, rows: list[dict], t0: float) -> None:
    """One marker per registration at its exit stage (global, local_1, ...), failures apart."""
    ax.set_xlabel("time [s]")
    ax.set_title("SC Classifier exit stage")
    if not rows:
        ax.text(0.5, 0.5, "no registrations", ha="center", va="center", transform=ax.transAxes)
        return
    labels = [r["exit_stage"] if r["success"] else FAILED for r in rows]
    levels = sorted({s for s in labels if s != FAILED}, key=_stage_order) + (
        [FAILED] if FAILED in labels else []
    )
    y = [levels.index(s) for s in labels]
    colours = ["tab:red" if s == FAILED else "tab:blue" for s in labels]
    ax.scatter([r["stamp"] - t0 for r in rows], y, c=colours, s=12)
    ax.set_yticks(range(len(levels)), levels)
    ax.set_ylim(-0.5, len(levels) - 0.5)


def _stage_order(stage: str) -> tuple:
    """global first, then local_1, local_2, ... (other names after, by name)."""
    if stage == "global":
        return (0, 0, "")
    name, _, number = stage.rpartition("_")
    return (1, int(number), name) if number.isdigit() else (2, 0, stage)
