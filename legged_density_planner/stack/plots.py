"""Plots of a recorded run, like the paper's figures (matplotlib, Agg backend; no display).

``plot_run(bag_or_run, scenario, out_dir)`` writes

* ``density_path.png``: the density rho of the scenario (its planning obstacles, i.e.
  inflated by the robot radius; alpha from ``config/planner.yaml``) as a heat map
  clipped to [0, 1] as in :mod:`legged_density_planner.planning.figures`, the physical, inflated
  and sensing circles, the first planned path (/plan) and the walked base path (/odom)
  (the paper's Fig. "Quadruped robot executing the proposed global plan").
* ``trajectory.png``: base x(t), y(t) and yaw(t) (/odom) against the body reference
  (/body_reference, each message's pose at its stamp) and the first plan (its pose
  stamps: the plan's start time + flow time) (Fig. "state trajectory with desired
  density-based plan").
* ``grf.png``: ground reaction forces of FL FR RL RR, the MPC's commanded forces of its first
  node at each solution time (/mpc/solution) against the measured forces of the floor on the
  feet (/foot_contacts) (Fig. "GRFs produced by the feet"): per leg, the whole run's Fz with its
  peak and mean per gait cycle (the cycle from the touchdowns), beside a zoom on two gait cycles
  in the middle of the walk (Fx, Fy, Fz); the legend in a band under the axes.

No rclpy is needed: the bag is read with rosbags (:mod:`legged_density_planner.stack.bag`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from legged_density_planner.common.scenario import Scenario, load_scenario, scenarios_dir
from legged_density_planner.planning.density import DensityField
from legged_density_planner.planning.figures import draw_density
from legged_density_planner.ros import topics
from legged_density_planner.stack.bag import RunData, load_run

FILES = ("density_path.png", "trajectory.png", "grf.png")


def default_alpha() -> float:
    """The planner's alpha (``config/planner.yaml``, the folder above ``config/scenarios``;
    read here as YAML, as ``ros.params.config_defaults`` does, which needs rclpy's interfaces)."""
    with open(scenarios_dir().parent / "planner.yaml", encoding="utf-8") as f:
        return float(yaml.safe_load(f)["density_planner_node"]["ros__parameters"]["alpha"])


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def _first_plan(run: RunData):
    for entry in run.plans:
        if len(entry[1]) >= 2:
            return entry
    return None


def _extent(scenario, run: RunData, margin: float = 1.0):
    pts = [np.array([[scenario.start.x, scenario.start.y], scenario.goal], float)]
    for ob in scenario.planning_obstacles():
        c = np.asarray(ob.center, float)
        pts.append(np.array([c - ob.sensing_radius, c + ob.sensing_radius]))
    if len(run.base.t):
        pts.append(np.column_stack([run.base.x, run.base.y]))
    plan = _first_plan(run)
    if plan is not None:
        pts.append(plan[1])
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - margin, allp.max(axis=0) + margin
    return (lo[0], hi[0]), (lo[1], hi[1])


def _density_mesh(ax, field, extent, cell: float = 0.025):

    (x0, x1), (y0, y1) = extent
    return draw_density(ax, field, extent, nx=max(int((x1 - x0) / cell), 2) + 1,
                        ny=max(int((y1 - y0) / cell), 2) + 1, rasterized=True)


def density_path_figure(run: RunData, scenario, path, alpha: float) -> Path:
    plt = _pyplot()

    field = DensityField(scenario.goal, scenario.planning_obstacles(), alpha=alpha)
    extent = _extent(scenario, run)
    (x0, x1), (y0, y1) = extent
    width = 10.0
    height = min(max(0.8 * width * (y1 - y0) / (x1 - x0) + 1.0, 3.5), 9.0)   # axes ~80 % of the width
    fig, ax = plt.subplots(figsize=(width, height), dpi=110)
    mesh = _density_mesh(ax, field, extent)
    for k, ob in enumerate(scenario.planning_obstacles()):
        first = k == 0
        ax.add_patch(plt.Circle(ob.center, ob.physical_radius, color="black", alpha=0.8,
                                label="obstacle" if first else None))
        ax.add_patch(plt.Circle(ob.center, ob.radius, fill=False, color="red", lw=1.5,
                                label=f"unsafe set (+{scenario.robot_radius:g} m robot radius)" if first else None))
        ax.add_patch(plt.Circle(ob.center, ob.sensing_radius, fill=False, color="white", ls="--", lw=1.0,
                                label="sensing region" if first else None))
    if run.obstacles:       # the obstacles the robot mapped itself (--perception lidar): the last map
        t_last, rows = run.obstacles[-1]
        for k, (cx, cy, r, _) in enumerate(rows):
            ax.add_patch(plt.Circle((cx, cy), r, fill=False, color="deepskyblue", lw=1.5, ls=(0, (4, 2)),
                                    label=f"mapped by the lidar (t = {t_last:.1f} s)" if k == 0 else None))
        for k, (t, rows) in enumerate(_first_mapped(run.obstacles)):
            i = min(int(np.searchsorted(run.base.t, t)), len(run.base.t) - 1) if len(run.base.t) else None
            if i is not None:
                ax.plot(run.base.x[i], run.base.y[i], "^", color="deepskyblue", mec="black", ms=6,
                        label="robot when an obstacle was first mapped" if k == 0 else None)
    plan = _first_plan(run)
    if plan is not None:
        t, pts = plan[0], plan[1]
        ax.plot(pts[:, 0], pts[:, 1], color="tab:orange", lw=2.0, ls="--",
                label=f"first plan (t = {t:.2f} s)")
    if len(run.base.t):
        ax.plot(run.base.x, run.base.y, color="cyan", lw=2.0,
                label=f"walked base path ({run.base.t[-1] - run.base.t[0]:.1f} s)")
    ax.plot(scenario.start.x, scenario.start.y, "o", color="white", mec="black", ms=7, label="start")
    ax.plot(*scenario.goal, "*", color="gold", mec="black", ms=14, label="goal")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    missing = [name for name, ok in (("/plan", plan is not None), ("/odom", len(run.base.t) > 0)) if not ok]
    ax.set_title(f"{scenario.name}: density $\\rho$ ($\\alpha$ = {alpha:g})"
                 + (f" - no {', '.join(missing)} in the run" if missing else ""))
    ax.legend(loc="upper left", fontsize=7, framealpha=0.85, ncol=2)
    fig.colorbar(mesh, ax=ax, shrink=0.85, label="$\\rho(x)$, clipped to [0, 1]")
    return _save(plt, fig, path)


def _first_mapped(updates, tolerance: float = 0.3) -> list:
    """[(t, row)] of each obstacle's first appearance in the /obstacles updates (an obstacle is
    the same one while its centre stays within ``tolerance`` of a row mapped before)."""
    seen, out = [], []
    for t, rows in updates:
        for row in rows:
            if not any(np.hypot(*(row[:2] - old[:2])) < tolerance for old in seen):
                seen.append(row)
                out.append((t, row))
    return out


def trajectory_figure(run: RunData, path) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 7.5), dpi=110, sharex=True)
    base, ref = run.base, run.reference
    plan = _first_plan(run)
    spans = [a for a in (base.t, ref.t) if len(a)]
    span = (min(a.min() for a in spans), max(a.max() for a in spans)) if spans else None
    if plan is not None and len(plan) > 2:
        keep = np.ones(len(plan[2]), bool) if span is None else plan[2] <= span[1]
        plan_t, plan_xy = plan[2][keep], plan[1][keep]    # a plan's flow time may run far beyond the run
    else:
        plan_t, plan_xy = np.zeros(0), np.zeros((0, 2))
    rows = (("x [m]", base.x, ref.x, 0), ("y [m]", base.y, ref.y, 1), ("yaw [rad]", base.yaw, ref.yaw, None))
    for ax, (label, measured, reference, col) in zip(axes, rows):
        if len(base.t):
            ax.plot(base.t, measured, color="tab:blue", lw=1.5, label="base (/odom)")
        if len(ref.t):
            ax.plot(ref.t, reference, color="tab:orange", lw=1.5, ls="--", label="reference (/body_reference)")
        if col is not None and len(plan_t):
            ax.plot(plan_t, plan_xy[:, col], color="tab:green", lw=1.0, ls=":",
                    label="first plan (/plan, stamps = flow time)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if span is not None and span[1] > span[0]:
        axes[-1].set_xlim(*span)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("sim time [s]")
    axes[0].set_title("Base trajectory against the density plan and the body reference")
    return _save(plt, fig, path)


DEFAULT_GAIT_PERIOD = 0.5      # s: the zoom's cycle when the contacts show none


def gait_period(forces) -> float | None:
    """The gait cycle (s): the median time between touchdowns of each leg (contact flags
    rising), over the legs that step at least three times; None if none does."""
    periods = []
    for leg in range(forces.contact.shape[1]):
        c = forces.contact[:, leg].astype(bool)
        down = forces.t[1:][c[1:] & ~c[:-1]]
        if len(down) >= 3:
            periods.append(float(np.median(np.diff(down))))
    return float(np.median(periods)) if periods else None


def zoom_window(run: RunData, cycles: float = 2.0) -> tuple[float, float, float]:
    """(start, end, period) of ``cycles`` gait cycles in the middle of the walk: centred on the
    middle of the samples where some foot is in the air, from a touchdown of the first leg."""
    meas = run.measured_forces if len(run.measured_forces.t) else run.mpc_forces
    if not len(meas.t):
        return 0.0, 1.0, DEFAULT_GAIT_PERIOD
    period = gait_period(meas) or gait_period(run.mpc_forces) or DEFAULT_GAIT_PERIOD
    swinging = meas.t[~meas.contact.all(axis=1)] if meas.contact.size else np.zeros(0)
    t_lo, t_hi = float(meas.t[0]), float(meas.t[-1])
    middle = float(np.median(swinging)) if len(swinging) else 0.5 * (t_lo + t_hi)
    start = middle - 0.5 * cycles * period
    c = meas.contact[:, 0].astype(bool) if meas.contact.size else np.zeros(0, bool)
    downs = meas.t[1:][c[1:] & ~c[:-1]] if len(c) > 1 else np.zeros(0)
    if len(downs):
        start = float(downs[np.argmin(np.abs(downs - start))])
    start = min(max(start, t_lo), max(t_lo, t_hi - cycles * period))
    end = start + cycles * period
    return start, (min(end, t_hi) if t_hi > start else end), period


def _cycle_envelope(t, values, period: float):
    """Per gait cycle: (cycle mid times, max, mean) of ``values``; empty if there are none."""
    if not len(t):
        return np.zeros(0), np.zeros(0), np.zeros(0)
    k = np.floor((t - t[0]) / period).astype(int)
    mids, highs, means = [], [], []
    for i in np.unique(k):
        v = values[k == i]
        mids.append(t[0] + (i + 0.5) * period)
        highs.append(v.max())
        means.append(v.mean())
    return np.array(mids), np.array(highs), np.array(means)


def grf_plot(run: RunData):
    """The GRF figure (not saved): per leg (rows), the whole run's Fz (raw, and its per-cycle
    peak and mean) beside a zoom on two gait cycles of Fx, Fy and Fz, measured against the
    MPC's; the legend in a band under the axes, clear of the title. Returns (figure, axes dict
    {"whole": [4 axes], "zoom": [[3 axes] per leg]}, (zoom start, end, gait period))."""
    plt = _pyplot()
    meas, mpc = run.measured_forces, run.mpc_forces
    legs = topics.FOOT_ORDER
    fig = plt.figure(figsize=(15.0, 9.5), dpi=110)
    grid = fig.add_gridspec(len(legs), 4, width_ratios=(2.3, 1.0, 1.0, 1.0), left=0.05, right=0.99, top=0.9,
                            bottom=0.13, wspace=0.25, hspace=0.35)
    t0, t1, period = zoom_window(run)
    whole, zoom = [], []
    for i, leg in enumerate(legs):
        ax = fig.add_subplot(grid[i, 0], sharex=whole[0] if whole else None)
        if len(meas.t):
            ax.plot(meas.t, meas.force[:, i, 2], color="tab:blue", lw=0.5, alpha=0.35)
            mids, highs, means = _cycle_envelope(meas.t, meas.force[:, i, 2], period)
            ax.plot(mids, highs, color="tab:blue", lw=1.6, marker=".", ms=3)
            ax.plot(mids, means, color="tab:blue", lw=1.2, ls="--")
        if len(mpc.t):
            ax.step(mpc.t, mpc.force[:, i, 2], where="post", color="tab:orange", lw=0.6, alpha=0.5)
        ax.axvspan(t0, t1, color="0.5", alpha=0.18, lw=0)
        ax.set_ylabel(f"{leg}  $F_z$ [N]")
        ax.grid(alpha=0.3)
        ax.set_gid(f"grf-whole-{leg}")
        if i == 0:
            ax.set_title(f"whole run: $F_z$ (per {period:.2f} s gait cycle: peak and mean); zoom shaded", fontsize=9)
        whole.append(ax)
        row = []
        for j, axis in enumerate("xyz"):
            z = fig.add_subplot(grid[i, 1 + j], sharex=zoom[0][0] if zoom else None)
            if len(meas.t):
                keep = (meas.t >= t0 - period) & (meas.t <= t1 + period)
                z.plot(meas.t[keep], meas.force[keep, i, j], color="tab:blue", lw=1.2)
            if len(mpc.t):
                keep = (mpc.t >= t0 - period) & (mpc.t <= t1 + period)
                z.step(mpc.t[keep], mpc.force[keep, i, j], where="post", color="tab:orange", lw=1.4)
            z.set_xlim(t0, t1)
            z.grid(alpha=0.3)
            z.set_gid(f"grf-zoom-{leg}-{axis}")
            if i == 0:
                z.set_title(f"two gait cycles: $F_{axis}$ [N]", fontsize=9)
            row.append(z)
        zoom.append(row)
    if len(meas.t) or len(mpc.t):
        spans = [a for a in (meas.t, mpc.t) if len(a)]
        whole[0].set_xlim(min(a[0] for a in spans), max(a[-1] for a in spans))
    for ax in (whole[-1], *zoom[-1]):
        ax.set_xlabel("sim time [s]")
    missing = [name for name, n in (("/foot_contacts", len(meas.t)), ("/mpc/solution", len(mpc.t))) if not n]
    title = "Ground reaction forces of the floor on the feet (FL front left, FR front right, RL rear left, RR rear right)"
    if missing:
        title += f"\nno {', '.join(missing)} in the run"
    fig.suptitle(title, fontsize=11, y=0.985)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="tab:blue", lw=1.2, label="measured (/foot_contacts)"),
               Line2D([], [], color="tab:blue", lw=1.6, marker=".", label="measured, peak of each gait cycle"),
               Line2D([], [], color="tab:blue", lw=1.2, ls="--", label="measured, mean of each gait cycle"),
               Line2D([], [], color="tab:orange", lw=1.4, label="MPC (/mpc/solution, node 0)")]
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.005), ncol=len(handles), fontsize=9,
               frameon=True)
    return fig, {"whole": whole, "zoom": zoom}, (t0, t1, period)


def grf_figure(run: RunData, path) -> Path:
    plt = _pyplot()
    fig, _, _ = grf_plot(run)
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_run(run, scenario, out_dir, *, alpha: float | None = None) -> list[Path]:
    """Write density_path.png, trajectory.png and grf.png to ``out_dir``; return their paths.

    ``run``: a rosbag2 folder or a :class:`legged_density_planner.stack.bag.RunData`;
    ``scenario``: a Scenario or a scenario name / YAML path; ``alpha`` defaults to the
    planner's (``config/planner.yaml``)."""

    if not isinstance(run, RunData):
        run = load_run(run)
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    alpha = default_alpha() if alpha is None else float(alpha)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [density_path_figure(run, scenario, out / FILES[0], alpha),
            trajectory_figure(run, out / FILES[1]),
            grf_figure(run, out / FILES[2])]
