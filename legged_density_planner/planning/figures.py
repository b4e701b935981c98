"""Figures of the paper, re-made from our planner (matplotlib, Agg backend; no rclpy).

Single-integrator study (paper Section IV, Fig. "Solution trajectories for varying
values of (a) sensing radius s2 and (b) tuning parameter alpha"):

* target (10, 0); two unsafe discs of radius r1 = r2 = 2.5; s1 = 3.
* The paper gives neither the disc centres nor the start. We use
  start (-8, 0), disc 1 at (-3, -1.5), disc 2 at (5, 1.5) (``SINGLE_INTEGRATOR_START``,
  ``SINGLE_INTEGRATOR_CENTERS``): both discs cut the straight line from start to target
  (each centre is 1.5 m off it, less than r = 2.5), so the path has to pass over disc 1
  and under disc 2. The unsafe discs are 8.5 m apart, so even with s2 = 5 the sensing
  regions do not overlap (s1 + s2 = 8 < 8.54) and the target stays outside them
  (5.22 m from disc 2's centre).
* Panel (a): s2 in {3, 4, 5}, alpha = 0.2, dt = 0.01. Panel (b): alpha in {0.2, 0.002},
  dt = 0.1, s2 = 4.
* The flow is u = gain * grad rho with the authors' gain 25 and inf-norm saturation 0.5,
  integrated with the paper's fixed-step explicit Euler (``method="euler"``; our safety
  step limits still apply), so panel (b) shows the step-size effect the paper describes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from legged_density_planner.planning.density import DensityField
from legged_density_planner.common.interfaces import CircularObstacle
from legged_density_planner.planning.planner import PlannedPath, plan_path

SINGLE_INTEGRATOR_GOAL = (10.0, 0.0)
SINGLE_INTEGRATOR_START = (-8.0, 0.0)
SINGLE_INTEGRATOR_CENTERS = ((-3.0, -1.5), (5.0, 1.5))
SINGLE_INTEGRATOR_RADIUS = 2.5
SINGLE_INTEGRATOR_S1 = 3.0
SINGLE_INTEGRATOR_S2_VALUES = (3.0, 4.0, 5.0)
SINGLE_INTEGRATOR_ALPHAS = (0.2, 0.002)
SINGLE_INTEGRATOR_S2_FOR_ALPHA = 4.0
#: Flow settings of the study (the authors' code: gain 25, inf-norm saturation 0.5).
SINGLE_INTEGRATOR_SETTINGS = dict(gain=25.0, saturation=0.5, method="euler",
                                  max_steps=200_000, min_speed=0.0)


def single_integrator_field(s2: float, alpha: float) -> DensityField:
    c1, c2 = SINGLE_INTEGRATOR_CENTERS
    return DensityField(SINGLE_INTEGRATOR_GOAL,
                        [CircularObstacle(c1, SINGLE_INTEGRATOR_RADIUS, SINGLE_INTEGRATOR_S1),
                         CircularObstacle(c2, SINGLE_INTEGRATOR_RADIUS, s2)],
                        alpha=alpha)


def single_integrator_runs() -> dict[str, list[tuple[str, DensityField, PlannedPath]]]:
    """The runs of both panels: {"a": [(label, field, path), ...], "b": [...]}."""
    runs: dict[str, list[tuple[str, DensityField, PlannedPath]]] = {"a": [], "b": []}
    for s2 in SINGLE_INTEGRATOR_S2_VALUES:
        field = single_integrator_field(s2, 0.2)
        path = plan_path(field, SINGLE_INTEGRATOR_START, dt=0.01, **SINGLE_INTEGRATOR_SETTINGS)
        runs["a"].append((f"$s_2 = {s2:g}$", field, path))
    for alpha in SINGLE_INTEGRATOR_ALPHAS:
        field = single_integrator_field(SINGLE_INTEGRATOR_S2_FOR_ALPHA, alpha)
        path = plan_path(field, SINGLE_INTEGRATOR_START, dt=0.1, **SINGLE_INTEGRATOR_SETTINGS)
        runs["b"].append((f"$\\alpha = {alpha:g}$", field, path))
    return runs


_COLORS = ["white", "tab:orange", "tab:red", "tab:pink", "tab:cyan"]


def _turning_angles(points: np.ndarray) -> np.ndarray:
    d = np.diff(points, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    return np.abs(np.angle(np.exp(1j * np.diff(heading))))


def _zoom_inset(ax, runs, half: float = 0.08) -> None:
    """An inset around the place where the first run turns most often by > 0.5 rad
    (the zig-zag of explicit Euler with a large step), if it does at all."""
    turns = np.flatnonzero(_turning_angles(runs[0][2].points) > 0.5)
    if turns.size == 0:
        return
    cx, cy = runs[0][2].points[turns[turns.size // 2] + 1]
    inset = ax.inset_axes([0.02, 0.60, 0.30, 0.36])
    for i, (_, _, path) in enumerate(runs):
        inset.plot(path.points[:, 0], path.points[:, 1], ".-", color=_COLORS[i % len(_COLORS)],
                   lw=1.0, ms=2.5)
    inset.set_xlim(cx - half, cx + half)
    inset.set_ylim(cy - half, cy + half)
    inset.set_aspect("equal")
    inset.set_facecolor("0.25")
    inset.set_title(f"zoom around ({cx:.2f}, {cy:.2f})", fontsize=7, color="white", pad=2)
    inset.tick_params(labelsize=6, colors="white")
    ax.indicate_inset_zoom(inset, edgecolor="white")


def draw_density(ax, field: DensityField, extent, nx: int = 361, ny: int = 181, **mesh_kwargs):
    """rho on an nx x ny grid over extent ((x0, x1), (y0, y1)) as a heat map; returns the mesh.

    rho is +inf at the goal and 1 at 1 m from it without obstacles: shown clipped to [0, 1]."""
    (x0, x1), (y0, y1) = extent
    gx, gy = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    rho = field.rho(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    return ax.pcolormesh(gx, gy, np.clip(rho, 0.0, 1.0), shading="auto", cmap="viridis", vmin=0.0,
                         vmax=1.0, **mesh_kwargs)


def _draw_panel(ax, field: DensityField, runs, title: str, extent) -> None:
    import matplotlib.pyplot as plt

    (x0, x1), (y0, y1) = extent
    mesh = draw_density(ax, field, extent, nx=361, ny=181)
    for k, ob in enumerate(field.obstacles):
        ax.add_patch(plt.Circle(ob.center, ob.radius, color="black", alpha=0.55,
                                label="unsafe set" if k == 0 else None))
        ax.add_patch(plt.Circle(ob.center, ob.radius, fill=False, color="red", lw=1.5))
    drawn = set()
    for i, (label, run_field, path) in enumerate(runs):
        color = _COLORS[i % len(_COLORS)]
        for ob in run_field.obstacles:
            key = (ob.center, ob.sensing_radius)
            if key in drawn:
                continue
            drawn.add(key)
            ax.add_patch(plt.Circle(ob.center, ob.sensing_radius, fill=False, ls="--",
                                    color=color if i else "white", lw=1.0))
        status = "" if path.reached_goal else f" ({path.reason.value})"
        ax.plot(path.points[:, 0], path.points[:, 1], color=color, lw=2.0,
                label=f"{label}{status}, {path.length:.1f} m")
    ax.plot(*SINGLE_INTEGRATOR_START, "o", color="white", mec="black", ms=7, label="start")
    ax.plot(*field.goal, "*", color="gold", mec="black", ms=14, label="target")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="lower left", fontsize=8, framealpha=0.85)
    return mesh


def single_integrator_figure(out_dir) -> list[Path]:
    """Draw panels (a) and (b) as PNG files in ``out_dir``; return their paths."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = single_integrator_runs()
    extent = ((-10.0, 12.0), (-6.5, 6.5))
    files = []
    panels = (
        ("a", "(a) sensing radius $s_2$ ($\\alpha = 0.2$, dt = 0.01 s)",
         "single_integrator_a_sensing_radius.png"),
        ("b", f"(b) $\\alpha$ ($s_2 = {SINGLE_INTEGRATOR_S2_FOR_ALPHA:g}$, dt = 0.1 s)",
         "single_integrator_b_alpha.png"),
    )
    for key, title, name in panels:
        fig, ax = plt.subplots(figsize=(9.0, 5.8), dpi=110)
        label, field, _ = runs[key][0]
        mesh = _draw_panel(ax, field, runs[key], title, extent)
        if key == "b":
            _zoom_inset(ax, runs[key])
        fig.colorbar(mesh, ax=ax, shrink=0.8,
                     label=f"$\\rho(x)$ for {label}, clipped to [0, 1]")
        fig.tight_layout()
        path = out / name
        fig.savefig(path)
        plt.close(fig)
        files.append(path)
    return files
