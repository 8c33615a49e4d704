"""trajectory.png: the replay's x-y trajectory, aligned to the ground truth when there is one
(matplotlib is optional)."""

from __future__ import annotations

import io

from ...io import trajectory as traj

PLOT_FILE = "trajectory.png"


def plot_trajectory(poses: list, plot_data: tuple | None, align: str, title: str) -> tuple[bytes | None, str]:
    """(PNG, '') of the x-y plot of `poses` [(stamp, pose)] (with `plot_data` from the
    ground-truth metrics: both trajectories, aligned), or (None, why there is no plot)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None, "no trajectory plot: matplotlib is not installed"
    try:
        fig, ax = plt.subplots(figsize=(6, 6))
        est = traj.relative_to_first([T for _, T in poses])
        if plot_data is not None:
            est_rel, ref_rel, S = plot_data
            p = est_rel[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
            ax.plot(ref_rel[:, 0, 3], ref_rel[:, 1, 3], "k--", label="ground truth")
            ax.plot(p[:, 0], p[:, 1], "b-", label=f"DIPR ({align}-aligned)")
        else:
            ax.plot(est[:, 0, 3], est[:, 1, 3], "b-", label="DIPR")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend()
        ax.set_title(title)
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=100)
        plt.close(fig)
        return png.getvalue(), ""
    except Exception as exc:  # a plot must never lose the other outputs
        return None, f"no trajectory plot: {exc}"
