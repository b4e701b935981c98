"""Small helpers shared by the benchmark scripts: machine info, a text table, a JSON file."""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import sys
from importlib import metadata
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def calibration() -> dict:
    """How fast this machine is right now, so that a slow day shows beside the numbers: a plain
    Python loop of a million additions (s, best of 3) and one MuJoCo step of the standing Go1
    (us, median of 1000)."""
    import time

    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        total = 0
        for i in range(1_000_000):
            total += i
        best = min(best, time.perf_counter() - t0)
    out = {"million_additions_s": round(best, 4)}
    try:
        import mujoco

        from mujoco_bridge.sim import Go1Sim

        sim = Go1Sim()
        steps = []
        for _ in range(1000):
            t0 = time.perf_counter()
            mujoco.mj_step(sim.model, sim.data)
            steps.append(time.perf_counter() - t0)
        out["mj_step_us"] = round(sorted(steps)[len(steps) // 2] * 1e6, 2)
    except Exception as exc:    # noqa: BLE001 - a calibration figure must not stop a benchmark
        out["mj_step_error"] = repr(exc)
    return out


def machine_info(**extra) -> dict:
    """What the numbers depend on: CPUs, load, Python and library versions, and the date."""
    info = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "cpu_count": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "numpy": _version("numpy"),
        "mujoco": _version("mujoco"),
        "rclpy": _version("rclpy"),
        "numba": _version("numba"),
        "calibration": calibration(),
    }
    if hasattr(os, "getloadavg"):
        info["loadavg_1_5_15_at_start"] = [round(x, 2) for x in os.getloadavg()]
    info.update(extra)
    return info


def fmt(value, digits: int = 3) -> str:
    """A number for a table: thousands separators for big values, `digits` significant otherwise."""
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, int) or (isinstance(value, float) and abs(value) >= 1000):
        return f"{value:,.0f}"
    return f"{value:.{digits}g}"


def print_table(headers, rows, title: str | None = None) -> str:
    """Print rows (sequences of cells; numbers go through ``fmt``) as an aligned table; return it."""
    cells = [[str(h) for h in headers]] + [[fmt(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]

    def line(row):
        # first column left-aligned (names), the others right-aligned (numbers)
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(row, widths)))

    out = []
    if title:
        out.append(title)
    out.append(line(cells[0]))
    out.append("  ".join("-" * w for w in widths))
    out.extend(line(r) for r in cells[1:])
    text = "\n".join(out)
    print(text, flush=True)
    return text


def write_json(path, data: dict) -> Path:
    """Write ``data`` as indented JSON (creating the folder); return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)
    return path
