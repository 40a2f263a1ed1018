"""Plot a robot plan (PNG, matplotlib Agg): joint angles over time, and the TCP path against
the demonstrated object path (table frame)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from perception.atomic import atomic_write
from robot_transfer.types import RobotPlan


def plot_plan(plan: RobotPlan, path: str | Path, T_table_object_demo: np.ndarray | None = None,
              title: str = "") -> Path:
    """Write a two-panel PNG of ``plan``.

    Parameters
    ----------
    plan : RobotPlan
    path : str or Path
        Output ``.png``.
    T_table_object_demo : ndarray, shape (n_frames, 4, 4), optional
        The demonstrated object poses (NaN rows are skipped), drawn for comparison.
    title : str
        Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 5.5))
    ax = fig.add_subplot(1, 2, 1)
    for j in range(plan.n_joints):
        ax.plot(plan.t_s, plan.q[:, j], lw=1.2, label=plan.joint_names[j])
    for a in plan.aps:
        if a.ok and a.duration_s > 0:
            ax.axvspan(a.t_start_s, a.t_start_s + a.duration_s, alpha=0.06 if a.index % 2 else 0.0,
                       color="k")
            ax.text(a.t_start_s + a.duration_s / 2, 1.0, a.label, rotation=90, fontsize=7,
                    ha="center", va="top", transform=ax.get_xaxis_transform())
        elif not a.ok:
            ax.axvline(a.t_start_s, color="r", ls="--", lw=1)
            ax.text(a.t_start_s, 0.02, f"{a.label} failed: {a.reason_code}", rotation=90, fontsize=7,
                    color="r", transform=ax.get_xaxis_transform())
    ax.set_xlabel("time (s)")
    ax.set_ylabel("joint position (rad)")
    ax.set_title(f"{plan.robot}: joint trajectory")
    ax.legend(fontsize=7, loc="lower right", ncol=2)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    p = plan.T_table_ee[:, :3, 3]
    ax3.plot(p[:, 0], p[:, 1], p[:, 2], "b-", lw=1.5, label="robot TCP")
    po = plan.T_table_object_plan[:, :3, 3]
    ax3.plot(po[:, 0], po[:, 1], po[:, 2], "g-", lw=1, alpha=0.8, label="planned object")
    if T_table_object_demo is not None:
        d = np.asarray(T_table_object_demo)[:, :3, 3]
        d = d[np.all(np.isfinite(d), axis=1)]
        ax3.plot(d[:, 0], d[:, 1], d[:, 2], "k--", lw=1, alpha=0.7, label="demonstrated object")
    b = plan.T_table_base[:3, 3]
    allp = np.concatenate([p, po, b[None]], axis=0)
    allp = allp[np.all(np.isfinite(allp), axis=1)]  # failed APs leave NaN poses; the base is finite
    mid, half = (allp.max(0) + allp.min(0)) / 2, max(float(np.ptp(allp, axis=0).max()) / 2, 0.05)
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(max(0.0, mid[2] - half), max(0.0, mid[2] - half) + 2 * half)
    ax3.set_box_aspect((1, 1, 1))  # equal scales: the path is seen undistorted
    ax3.scatter([b[0]], [b[1]], [b[2]], c="r", marker="^", s=40, label="robot base")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("TCP path vs object path (table frame)")
    ax3.legend(fontsize=7)
    n_ok = sum(a.ok for a in plan.aps)
    fig.suptitle(title or f"robot plan: {n_ok}/{len(plan.aps)} APs planned")
    fig.tight_layout()
    path = Path(path)
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)
    return path
