"""Figures of a closed-loop run, after the paper's Figures 2-8 (matplotlib, Agg)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fmu_src.model import ArmModel  # noqa: E402
from harness.verification import checks as ck  # noqa: E402

#: The most curves a time plot labels in its legend (spread evenly over them when there are more).
LEGEND_ENTRIES = 16


def legend_indices(n_curves: int, most: int = LEGEND_ENTRIES) -> set:
    """Which of ``n_curves`` curves a legend labels: all of them up to ``most``, else ``most``
    spread evenly from the first to the last. A legend of dozens of entries cannot be read,
    and laying it out was a third of the time of the figures of a 2 x 32 arm."""
    if n_curves <= most:
        return set(range(n_curves))
    return set(np.linspace(0, n_curves - 1, most).round().astype(int).tolist())


def _poses(result, params, n_poses=11):
    model = ArmModel(params)
    N = params.n_segments
    idx = np.linspace(0, result.size - 1, n_poses).round().astype(int)
    poses = []
    for k in idx:
        theta = [result[f"plant.theta[{i}]"][k] for i in (1, 2)]
        phi = [[result[f"plant.phi[{i},{j}]"][k] for j in range(1, N + 1)] for i in (1, 2)]
        poses.append(model.point_positions(model.coordinates_from(theta, phi)))
    return poses


def scenario_figures(result, scenario, out_dir) -> list[Path]:
    """Write ``arm_poses.png``, ``joint_angles.png``, ``spring_angles.png``,
    ``joint_torques.png``, ``lumped_moments.png`` and ``friction.png``; return their paths."""
    out_dir = Path(out_dir)
    t = result["time"]
    N = scenario.n_segments
    title = f"{scenario.name} path"
    paths = []

    def save(fig, name):
        p = out_dir / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    # Figures 2 and 6: stroboscopic poses with the tip paths.
    fig, ax = plt.subplots(figsize=(6, 5))
    for P in _poses(result, scenario.arm_parameters()):
        ax.plot(P[:, 0], P[:, 1], "-o", color="0.6", ms=2, lw=1)
    for i, col in ((1, "tab:red"), (2, "darkred")):
        ax.plot(result[f"controller.x_des[{i}]"], result[f"controller.y_des[{i}]"], "--", color="k", lw=0.8,
                label="desired" if i == 1 else None)
        ax.plot(result[f"plant.x_tip[{i}]"], result[f"plant.y_tip[{i}]"], color=col, lw=1.5,
                label=f"tip of link {i}")
    ax.set_aspect("equal")
    ax.set_xlabel("X0 (m)")
    ax.set_ylabel("Y0 (m)")
    ax.set_title(f"{title}: arm poses and tip paths")
    ax.legend(fontsize=8)
    save(fig, "arm_poses.png")

    def time_plot(name, curves, ylabel, what, small_legend=False):
        fig, ax = plt.subplots(figsize=(6, 4))
        labelled = legend_indices(len(curves))
        for k, (values, label) in enumerate(curves):
            ax.plot(t, values, lw=1 if small_legend else 1.5, label=label if k in labelled else None)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}: {what}")
        ax.legend(**(dict(fontsize=7, ncol=2) if small_legend else {}))
        save(fig, name)

    springs = [(i, j) for i in (1, 2) for j in range(1, N + 1)]
    # Figures 3 and 7: joint angles and spring deformations.
    time_plot("joint_angles.png", [(np.degrees(result[f"plant.theta[{i}]"]), f"theta_{i}") for i in (1, 2)],
              "joint angle (deg)", "joint angles")
    time_plot("spring_angles.png", [(np.degrees(result[f"plant.phi[{i},{j}]"]), f"phi_{i}{j}") for i, j in springs],
              "spring angle (deg)", "spring deformations", small_legend=True)
    # Figures 4 and 8: the joint torques and lumped moments that acted on the arm. In an interface
    # system those are the plant's interface springs' (averaged over each step); the controller's
    # tau and M there are its law at its sample, applied to nothing, and are not drawn.
    applied = lambda name: ck.applied_torque(result, name)  # noqa: E731
    src = "plant.tau_if" if ck.uses_interface_springs(result) else "controller.tau"
    time_plot("joint_torques.png", [(applied(f"tau[{i}]"), f"{src}[{i}]") for i in (1, 2)],
              "joint torque on the arm (N m)", "joint torques applied")
    src = src.replace("tau", "M")
    time_plot("lumped_moments.png", [(applied(f"M[{i},{j}]"), f"{src}[{i},{j}]") for i, j in springs],
              "lumped moment on the arm (N m)", "lumped moments applied", small_legend=True)

    # Figure 5: friction torque against joint speed.
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    for i, ax in zip((1, 2), axes):
        ax.plot(result[f"plant.dtheta[{i}]"], result[f"plant.tau_f[{i}]"], lw=1)
        ax.set_xlabel(f"dtheta_{i} (rad/s)")
        ax.set_ylabel(f"tau_f{i} (N m)")
        ax.set_title(f"joint {i}")
    fig.suptitle(f"{title}: friction torque against joint speed")
    save(fig, "friction.png")
    return paths
