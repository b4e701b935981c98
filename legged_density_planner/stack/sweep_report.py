"""The results of a ``legged-nav sweep``: rows, files, statistics, report and grid (no rclpy).

* **Rows.** One row a world: its index, seed, the sweep's key, ``status`` (``ok``: the run
  ended and wrote its summary; ``failed``: an exception, a child that died or exited
  non-zero, no summary; ``timeout``: killed at the wall-clock limit), ``reason`` (empty when
  ok), ``task_wall_s`` (the world's process from start to end, start-up included), the
  world's parameters (:meth:`GeneratedWorld.parameters`) and every scalar of its
  ``summary.json`` flattened by :func:`flatten` (``timings.mpc_ms.median`` ->
  ``timings_mpc_ms_median``; lists of scalars get an index, ``goal_0``; the file lists
  ``plots`` and ``bag`` are left out; a non-finite number becomes None).
* **Files.** ``results.csv`` (columns: the union over the rows, in order of first
  appearance; empty cell = None) is rewritten whole, atomically, after every world, and
  is what an interrupted sweep resumes from (:func:`read_csv` turns the cells back into
  numbers and booleans); ``results.json`` holds the same rows with the sweep's parameters
  and the generator's regeneration counts.
* **Statistics** (:func:`distribution`): over the worlds where a metric has a value, n,
  min, median, p95 (numpy's linear interpolation between order statistics) and max.
* **Report** (:func:`write_report_md`): success rate (reached the goal and did not fall,
  over every world, failed runs counting as not reached), completed runs, falls,
  obstacle contacts, the distributions of clearance, tracking, final distance,
  estimation error, sim and wall times and the MPC and WBC update times, the slowest
  worlds, the failed worlds with their reasons, the regeneration counts.
* **Grid** (:func:`worlds_figure`): ``worlds.png``, one panel a world: physical discs,
  inflated unsafe and sensing circles, start with its yaw, goal, first planned path and
  walked path (:func:`run_paths`, from the world's bag).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from legged_density_planner.common.scenario import Scenario
from legged_density_planner.common.validation import number_from_text
from legged_density_planner.ros import topics
from legged_density_planner.stack import bag as bags, plots

#: The leading columns of every row, in this order.
ROW_KEYS = ("world", "seed", "sweep_key", "status", "reason", "task_wall_s")
STATUSES = ("ok", "failed", "timeout")
#: Columns that stay text when read back from results.csv.
TEXT_COLUMNS = {"sweep_key", "status", "reason", "scenario", "stop_reason", "mode", "layout", "wbc_mode", "state",
                "ros_discovery"}
SKIP = {"plots", "bag"}         # summary.json keys that are files, not metrics
#: (column, label) of the report's distributions.
DISTRIBUTIONS = (
    ("min_clearance_m", "min clearance to the discs (m)"),
    ("tracking_rms_m", "tracking RMS (m)"),
    ("final_distance_m", "final distance to the goal (m)"),
    ("estimation_position_error_m_rms", "estimate: horizontal position error RMS (m)"),
    ("estimation_position_error_m_final", "estimate: position error at the end (m)"),
    ("estimation_velocity_error_m_s_rms", "estimate: velocity error RMS (m/s)"),
    ("estimation_tilt_error_deg_rms", "estimate: tilt error RMS (deg)"),
    ("obstacle_contacts", "obstacle contact steps"),
    ("sim_time_s", "sim time (s)"),
    ("task_wall_s", "wall time of the world (s)"),
    ("realtime_factor", "real-time factor (sim s per wall s)"),
    ("timings_mpc_ms_median", "MPC update median (ms)"),
    ("timings_wbc_ms_median", "WBC update median (ms)"),
    ("timings_planner_ms_median", "planner update median (ms)"),
)
SLOWEST = 5
MAX_PANELS = 100
WALKED_POINTS = 400             # the walked path of paths.json, thinned to about this many points


def flatten(value, prefix: str = "") -> dict:
    """The scalars of a nested summary as one flat mapping (module docstring)."""
    out = {}
    if isinstance(value, dict):
        for key, v in value.items():
            if not prefix and key in SKIP:
                continue
            out.update(flatten(v, f"{prefix}_{key}" if prefix else str(key)))
    elif isinstance(value, (list, tuple)):
        if all(v is None or isinstance(v, (bool, int, float, str)) for v in value):
            for i, v in enumerate(value):
                out[f"{prefix}_{i}"] = v
    else:
        out[prefix] = None if isinstance(value, float) and not math.isfinite(value) else value
    return out


def failed_row(status: str, reason: str) -> dict:
    if status not in STATUSES[1:]:
        raise ValueError(f"status must be one of {list(STATUSES[1:])}, got {status!r}")
    return {"status": status, "reason": reason}


def columns(rows: list[dict]) -> list[str]:
    """ROW_KEYS, then every other key in order of first appearance."""
    seen = dict.fromkeys(ROW_KEYS)
    for row in rows:
        seen.update(dict.fromkeys(row))
    return list(seen)


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(column: str, text: str):
    if text == "":
        return None
    if column in TEXT_COLUMNS:
        return text
    if text in ("True", "False"):
        return text == "True"
    return number_from_text(text)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_csv(path, rows: list[dict]) -> None:
    """results.csv, rows sorted by world, rewritten atomically (a kill leaves the old or the new file)."""
    rows = sorted(rows, key=lambda r: r["world"])
    cols = columns(rows)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(cols)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in cols])
    _atomic_write(Path(path), text.getvalue())


def read_csv(path) -> list[dict]:
    """The rows of a results.csv, cells typed back (empty -> None, True/False, int, float)."""
    path = Path(path)
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.DictReader(f)
        missing = [k for k in ROW_KEYS if k not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: not a sweep's results.csv (no columns {missing})")
        rows = []
        for line, raw in enumerate(reader, start=2):
            row = {k: _parse(k, v or "") for k, v in raw.items() if k is not None}
            if not isinstance(row["world"], int) or row["status"] not in STATUSES:
                raise ValueError(f"{path}:{line}: world must be an integer and status one of {list(STATUSES)}, "
                                 f"got world {raw['world']!r}, status {raw['status']!r}")
            rows.append(row)
    return rows


def write_json(path, rows: list[dict], sweep: dict, generator: dict) -> None:
    data = {"sweep": sweep, "generator": generator, "aggregate": aggregate(rows),
            "rows": sorted(rows, key=lambda r: r["world"])}
    _atomic_write(Path(path), json.dumps(data, indent=2, allow_nan=False, default=str) + "\n")


def _numbers(rows, key) -> list[float]:
    return [float(r[key]) for r in rows if isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool)
            and math.isfinite(r[key])]


def distribution(values) -> dict | None:
    """n, min, median, p95, max of ``values`` (None when empty)."""
    a = np.asarray(list(values), float)
    if a.size == 0:
        return None
    return {"n": int(a.size), "min": float(a.min()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def succeeded(row: dict) -> bool:
    return row.get("status") == "ok" and row.get("reached_goal") is True and row.get("fell") is not True


def aggregate(rows: list[dict]) -> dict:
    """The sweep's counts and distributions (module docstring)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    contacts = [r for r in ok if (r.get("obstacle_contacts") or 0) > 0]
    return {
        "worlds": len(rows),
        "completed": len(ok),
        "failed": sum(1 for r in rows if r.get("status") == "failed"),
        "timeout": sum(1 for r in rows if r.get("status") == "timeout"),
        "succeeded": sum(1 for r in rows if succeeded(r)),
        "success_rate": sum(1 for r in rows if succeeded(r)) / len(rows) if rows else None,
        "falls": sum(1 for r in ok if r.get("fell") is True),
        "worlds_with_contacts": len(contacts),
        "contact_steps": int(sum(r.get("obstacle_contacts") or 0 for r in ok)),
        "stop_reasons": {k: sum(1 for r in ok if r.get("stop_reason") == k)
                         for k in sorted({str(r.get("stop_reason")) for r in ok})},
        "distributions": {key: distribution(_numbers(ok, key)) for key, _ in DISTRIBUTIONS},
    }


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "0/0"


def report_text(rows: list[dict], sweep: dict, generator: dict, figure: str | None = "worlds.png") -> str:
    """report.md (module docstring)."""
    a = aggregate(rows)
    n = a["worlds"]
    lines = [f"# Sweep: {n} worlds, seed {sweep.get('seed')}", "",
             f"State: {sweep.get('state')}. Generator parameters (key {sweep.get('key')}):", "",
             "| parameter | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in (sweep.get("generator") or {}).items()]
    reasons = ", ".join(f"{k} {v}" for k, v in a["stop_reasons"].items()) or "-"
    lines += ["", "## Outcome", "",
              f"- **success** (reached the goal, not fallen; failed runs count as not reached): "
              f"{_pct(a['succeeded'], n)}",
              f"- runs completed: {_pct(a['completed'], n)}; failed {a['failed']}, timed out {a['timeout']}",
              f"- falls: {_pct(a['falls'], a['completed'])} of the completed runs",
              f"- obstacle contacts: {_pct(a['worlds_with_contacts'], a['completed'])} of the completed runs had "
              f"any; {a['contact_steps']} contact steps in all",
              f"- stop reasons: {reasons}", "",
              "## Distributions (completed runs)", "",
              "| metric | n | min | median | p95 | max |", "|---|---|---|---|---|---|"]
    for key, label in DISTRIBUTIONS:
        d = a["distributions"][key]
        if d is not None:
            lines.append(f"| {label} | {d['n']} | " + " | ".join(_fmt(d[k]) for k in ("min", "median", "p95", "max"))
                         + " |")
    timed = sorted((r for r in rows if isinstance(r.get("task_wall_s"), (int, float))),
                   key=lambda r: -r["task_wall_s"])[:SLOWEST]
    lines += ["", "## Slowest worlds (wall time, start-up included)", "",
              "| world | status | discs | goal distance (m) | wall s | sim s | real-time factor | stop reason |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['world']} | {r['status']} | {_fmt(r.get('n_discs'))} | {_fmt(r.get('goal_distance_m'), 2)} | "
              f"{_fmt(r['task_wall_s'], 1)} | {_fmt(r.get('sim_time_s'), 1)} | {_fmt(r.get('realtime_factor'))} | "
              f"{_fmt(r.get('stop_reason'))} |" for r in timed]
    bad = [r for r in sorted(rows, key=lambda r: r["world"]) if not succeeded(r)]
    lines += ["", "## Worlds that did not succeed", ""]
    if bad:
        lines += ["| world | status | reason / stop reason | fell | contacts | final distance (m) |",
                  "|---|---|---|---|---|---|"]
        for r in bad:
            why = (r.get("reason") or "").replace("|", "/").replace("\n", " ") or _fmt(r.get("stop_reason"))
            lines.append(f"| {r['world']} | {r['status']} | {why} | {_fmt(r.get('fell'))} | "
                         f"{_fmt(r.get('obstacle_contacts'))} | {_fmt(r.get('final_distance_m'))} |")
    else:
        lines.append("None.")
    by = ", ".join(f"{k} {v}" for k, v in generator.get("by_reason", {}).items()) or "none"
    most = sorted(generator.get("per_world", {}).items(), key=lambda kv: -kv[1])[:SLOWEST]
    lines += ["", "## Generator", "",
              f"{generator.get('regenerated_worlds', 0)} of {generator.get('worlds', 0)} worlds were drawn again "
              f"before they satisfied the assumptions (sensing regions apart, start and goal outside them), "
              f"{generator.get('regenerations', 0)} rejected draws in all; a draw counts once under each "
              f"assumption it broke: {by}."]
    if most:
        lines.append("Most redrawn: " + ", ".join(f"world {k} ({v})" for k, v in most) + ".")
    if figure:
        lines += ["", "## Worlds", "", f"![the worlds, their plans and walks]({figure})"]
    return "\n".join(lines) + "\n"


def write_report_md(path, rows, sweep, generator, figure: str | None = "worlds.png") -> Path:
    _atomic_write(Path(path), report_text(rows, sweep, generator, figure))
    return Path(path)


def run_paths(bag_dir) -> dict:
    """The first planned path (/plan with two points or more) and the walked base path
    (/ground_truth/odom, else /odom; thinned to about WALKED_POINTS points) of a run's bag,
    as lists of [x, y]."""
    data = bags.read_bag(bag_dir, [topics.PLAN, topics.GROUND_TRUTH_ODOM, topics.ODOM])
    plan = next((pts for _, pts in bags.planned_paths(data) if len(pts) >= 2), np.zeros((0, 2)))
    base = bags.base_trajectory(data)
    step = max(1, len(base.x) // WALKED_POINTS)
    walked = np.column_stack([base.x, base.y])
    walked = np.vstack([walked[::step], walked[-1:]]) if len(walked) else walked
    r = lambda a: [[round(float(x), 4), round(float(y), 4)] for x, y in a]  # noqa: E731
    return {"plan": r(plan), "walked": r(walked)}


def _panel(plt, ax, scenario: Scenario, paths: dict | None, row: dict | None) -> None:
    for ob in scenario.planning_obstacles():
        ax.add_patch(plt.Circle(ob.center, ob.physical_radius, color="black", alpha=0.8))
        ax.add_patch(plt.Circle(ob.center, ob.radius, fill=False, color="red", lw=0.8))
        ax.add_patch(plt.Circle(ob.center, ob.sensing_radius, fill=False, color="tab:blue", ls="--", lw=0.7))
    s = scenario.start
    ax.plot(s.x, s.y, "o", color="white", mec="black", ms=4)
    ax.arrow(s.x, s.y, 0.5 * math.cos(s.yaw), 0.5 * math.sin(s.yaw), width=0.03, color="black",
             length_includes_head=True)
    ax.plot(*scenario.goal, "*", color="gold", mec="black", ms=9)
    pts = [np.array([[s.x, s.y], scenario.goal])]
    for ob in scenario.planning_obstacles():
        pts.append(np.array([np.subtract(ob.center, ob.sensing_radius), np.add(ob.center, ob.sensing_radius)]))
    for key, style in (("plan", dict(color="tab:orange", ls="--", lw=1.2)), ("walked", dict(color="tab:green",
                                                                                              lw=1.4))):
        p = np.asarray((paths or {}).get(key) or [], float).reshape(-1, 2)
        if len(p):
            ax.plot(p[:, 0], p[:, 1], **style)
            pts.append(p)
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - 0.4, allp.max(axis=0) + 0.4
    half = 0.5 * max(hi - lo)
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=5)
    if row is None:
        text, color = "not run", "gray"
    elif row.get("status") != "ok":
        text, color = row["status"], "red"
    elif succeeded(row):
        text, color = "reached", "green"
    else:
        text, color = ("fell" if row.get("fell") else str(row.get("stop_reason"))), "darkorange"
    if row is not None and (row.get("obstacle_contacts") or 0) > 0:
        text += ", contact"
    ax.set_title(f"world {scenario.name.rsplit('_w', 1)[-1]}: {text}", fontsize=7, color=color)


def worlds_figure(path, scenarios: list[Scenario], paths: list, rows: list, max_panels: int = MAX_PANELS) -> Path:
    """worlds.png: the first ``max_panels`` worlds in a grid (module docstring); ``paths`` and
    ``rows`` are per world (None where there is none)."""
    plt = plots._pyplot()
    n = min(len(scenarios), max_panels)
    cols = max(1, math.ceil(math.sqrt(n)))
    nrows = max(1, math.ceil(n / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(max(6.0, 2.4 * cols), 2.4 * nrows + 0.7), dpi=100, squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        if k < n:
            _panel(plt, ax, scenarios[k], paths[k], rows[k])
        else:
            ax.axis("off")
    shown = "" if n == len(scenarios) else f" (the first {n} of {len(scenarios)})"
    plural = "" if len(scenarios) == 1 else "s"
    fig.suptitle(f"{len(scenarios)} world{plural}{shown}\ndiscs (black), unsafe (red) and sensing (blue, dashed) "
                 f"after inflation;\nstart with its yaw, goal (star), first plan (orange, dashed), walked path "
                 f"(green)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
