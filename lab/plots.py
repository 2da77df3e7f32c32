"""The paper's figures from a run: paths over the threat map (Fig. 5), positions (Fig. 6), velocities
(Fig. 7), attitude and rates (Fig. 8), plus formation error and separations against time.

Input is a run's truth (``t``, ``eta``, ``nu`` arrays) and its world; output is PNG files. Matplotlib
runs headless (Agg backend).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from common.auv_model import BoolArray, FloatArray
from common.scenario import Scenario
from lab.metrics import TimeSeries, final_slots
from sim.world import Obstacles, threat_map

_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def plot_paths(path: Path, scenario: Scenario, obstacles: Obstacles, t: FloatArray, eta: FloatArray,
               title: str = "") -> None:
    """Fig. 5: vehicle paths (east horizontal, north vertical) over threat-map contours and obstacles."""
    pos = eta[:, :, :3]
    n_min = min(pos[..., 0].min(), 0.0) - 20
    n_max = max(pos[..., 0].max(), *(w[0] for w in scenario.mission.waypoints)) + 20
    e_min = pos[..., 1].min() - 30
    e_max = pos[..., 1].max() + 30
    fig, ax = plt.subplots(figsize=(7.5, 8))
    if obstacles.count:
        gn, ge = np.meshgrid(np.linspace(n_min, n_max, 220), np.linspace(e_min, e_max, 160), indexing="ij")
        grid = np.stack([gn, ge], axis=-1)
        field = threat_map(grid, obstacles.centres_horizontal(), scenario.controller.threat_k)
        cs = ax.contourf(ge, gn, field, levels=12, cmap="Reds", alpha=0.55)
        fig.colorbar(cs, ax=ax, shrink=0.6, label="threat, eq. (17)")
        for (cn, ce), r in zip(obstacles.centres_horizontal(), obstacles.radii(), strict=True):
            ax.add_patch(plt.Circle((ce, cn), r, color="0.25", alpha=0.85))
    for i in range(pos.shape[1]):
        c = _COLORS[i % len(_COLORS)]
        ax.plot(pos[:, i, 1], pos[:, i, 0], color=c, lw=1.6, label=f"AUV {i + 1}")
        ax.plot(pos[0, i, 1], pos[0, i, 0], "o", color=c)
        ax.plot(pos[-1, i, 1], pos[-1, i, 0], "s", color=c)
    slots = final_slots(scenario)
    ax.plot(slots[:, 1], slots[:, 0], "k+", ms=10, label="targets")
    # Formation snapshots every ~30 s show the split and the re-forming.
    every = max(1, round(30.0 / max(float(np.median(np.diff(t))), 1e-6))) if t.size > 1 else 1
    for k in range(0, t.shape[0], every):
        ax.plot(pos[k, :, 1], pos[k, :, 0], color="0.4", lw=0.6, ls=":")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.set_xlim(e_min, e_max)
    ax.set_ylim(n_min, n_max)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title or f"{scenario.name}: formation paths (dotted: formation every 30 s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _per_vehicle(ax: plt.Axes, t: FloatArray, y: FloatArray, label: str) -> None:
    for i in range(y.shape[1]):
        ax.plot(t, y[:, i], color=_COLORS[i % len(_COLORS)], lw=1.2, label=f"AUV {i + 1}")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def plot_states(run_dir: Path, t: FloatArray, eta: FloatArray, nu: FloatArray) -> list[Path]:
    """Figs. 6-8: positions, linear velocities, attitude and angular rates against time."""
    out = []
    specs = [
        ("positions.png", "Fig. 6: position states", [(eta[:, :, 0], "north x (m)"),
                                                       (eta[:, :, 1], "east y (m)"),
                                                       (eta[:, :, 2], "depth z (m)")]),
        ("velocities.png", "Fig. 7: linear velocities (body)", [(nu[:, :, 0], "surge u (m/s)"),
                                                                 (nu[:, :, 1], "sway v (m/s)"),
                                                                 (nu[:, :, 2], "heave w (m/s)")]),
        ("attitude.png", "Fig. 8: attitude and angular rates",
         [(np.degrees(eta[:, :, 3]), "pitch θ (deg)"), (np.degrees(eta[:, :, 4]), "yaw ψ (deg)"),
          (np.degrees(nu[:, :, 3]), "q (deg/s)"), (np.degrees(nu[:, :, 4]), "r (deg/s)")]),
    ]
    for name, title, rows in specs:
        fig, axes = plt.subplots(len(rows), 1, figsize=(8, 2.2 * len(rows)), sharex=True)
        for ax, (y, label) in zip(axes, rows, strict=True):
            _per_vehicle(ax, t, y, label)
        axes[0].legend(fontsize=8, ncol=4, loc="upper right")
        axes[-1].set_xlabel("time (s)")
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(run_dir / name, dpi=100)
        plt.close(fig)
        out.append(run_dir / name)
    return out


def plot_formation(path: Path, ts: TimeSeries, in_view: BoolArray | None = None) -> None:
    """Formation error and minimum separation / clearance against time."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    a1.plot(ts.t, ts.formation_error, color="C0")
    a1.axhline(0.5, color="0.5", ls="--", lw=0.8, label="0.5 m")
    a1.set_yscale("log")
    a1.set_ylabel("formation error (m, RMS)")
    if in_view is not None and in_view.size:
        any_view = in_view.any(axis=1)
        a1.fill_between(ts.t, 0, 1, where=any_view, transform=a1.get_xaxis_transform(), color="C3",
                        alpha=0.12, label="obstacle in view")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(ts.t, ts.min_separation, label="min vehicle separation")
    a2.plot(ts.t, np.minimum(ts.min_clearance, 100), label="min obstacle clearance")
    a2.set_ylabel("m")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
