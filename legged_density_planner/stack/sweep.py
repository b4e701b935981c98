"""``legged-nav sweep``: the whole stack on many random worlds, locally or on a Dask cluster (no rclpy).

``sweep(options)`` draws ``options.worlds`` worlds (:mod:`legged_density_planner.stack.worlds`),
runs each in a process of its own and writes ``DIR/results.csv``, ``results.json``,
``report.md`` and ``worlds.png`` (:mod:`legged_density_planner.stack.sweep_report`), and
each world's outputs to ``DIR/worlds/world_NNN/`` (scenario.yaml, world.log, summary.json,
paths.json, the plots, bag/).

* **One world, one process.** :func:`run_world` (the task) writes the world's scenario
  file and starts ``python -m legged_density_planner.stack.sweep_world`` on it: a
  one-process lockstep ``run_scenario`` (ROS discovery OFF, so nothing outside the process
  hears it, and a ROS domain id leased for it alone, :mod:`~legged_density_planner.stack.isolation`);
  no rclpy or MuJoCo state outlives a world. A child that exits non-zero, dies on a
  signal or writes no summary is a ``failed`` row with the reason (the last line of its
  log: the exception); one that runs past the wall-clock ``timeout`` is killed (its whole
  process group) and is a ``timeout`` row. The sweep goes on.
* **Parallelism.** ``jobs`` threads each wait on one world's process at a time
  (``concurrent.futures.ThreadPoolExecutor``: the work is in the children). With
  ``scheduler`` the same task function is submitted to ``distributed.Client(scheduler)``
  (the optional extra ``sweep``: ``pip install -e .[sweep]``); each Dask worker starts the
  world's process itself, so the workers need this package, and ``DIR`` should be on a
  filesystem they share with the client (rows and paths come back with the result in
  any case; the bags and plots stay where the worker wrote them).
* **Resume.** ``DIR/sweep.json`` holds the sweep's key: seed, state source and generator
  parameters. A run into a folder with another key is refused, naming the differences;
  otherwise the rows of ``results.csv`` (keyed by world index, seed and that key) are kept
  and only the other worlds run (``retry_failed`` runs the failed and timed-out ones again).
  Rows are written after every world, so Ctrl-C or a kill loses only the worlds in
  flight; Ctrl-C (or SIGTERM) kills them, writes the report of what is done, and returns.
* **Progress.** One text line per finished world, ``[#####...............] 12/50 ok 11
  failed 1 eta 4m`` (redrawn in place on a terminal): eta = remaining worlds x this run's
  wall time per finished world.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from legged_density_planner.common import robot
from legged_density_planner.common.scenario import PERCEPTIONS
from legged_density_planner.stack import sweep_report as report
from legged_density_planner.stack.worlds import GeneratedWorld, GeneratorParams, generate_worlds, \
    regeneration_summary

WORLD_MODULE = "legged_density_planner.stack.sweep_world"
STATES = ("estimated", "ground_truth")
TIMEOUT_BASE_S = 60.0            # default wall-clock limit of a world: base + per sim s * max_sim_time
TIMEOUT_PER_SIM_S = 20.0
SCHEDULER_ADDRESS = re.compile(r"^([a-z][a-z0-9+.-]*://)?[^\s/:]+:\d{1,5}$")
DASK_EXTRA = ('--scheduler needs Dask, the optional extra "sweep" of this package: pip install -e ".[sweep]" '
              '(or pip install "dask[distributed]")')
CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}   # one BLAS thread per world process
BAR_WIDTH = 20


class SweepError(ValueError):
    """A sweep that cannot start: bad options, a folder of another sweep, no Dask."""


def _integer(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SweepError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


@dataclass
class SweepOptions:
    """What ``legged-nav sweep`` was asked (module docstring)."""

    worlds: int
    seed: int
    out: Path
    jobs: int = 1
    scheduler: str | None = None       # a Dask scheduler address, tcp://HOST:8786
    timeout: float | None = None       # wall s per world; None: TIMEOUT_BASE_S + TIMEOUT_PER_SIM_S * max_sim_time
    state: str = "estimated"
    perception: str = "map"            # map | lidar: each world's scenario says so (--perception)
    max_speed: float | None = None     # m/s: each world's scenario max_speed (--max-speed); None: the default
    generator: GeneratorParams = field(default_factory=GeneratorParams)
    keep_bags: bool = True             # False: a world's bag is deleted once its paths and plots are made
    plots: bool = True                 # False: no plots of each world (the sweep's grid is drawn)
    retry_failed: bool = False
    quiet: bool = False

    def __post_init__(self):
        _integer("--worlds", self.worlds, 1)
        _integer("--seed", self.seed, 0)
        _integer("--jobs", self.jobs, 1)
        if self.timeout is not None and (isinstance(self.timeout, bool) or not isinstance(self.timeout, (int, float))
                                         or not self.timeout > 0):
            raise SweepError(f"--timeout must be a number of seconds > 0, got {self.timeout!r}")
        if self.state not in STATES:
            raise SweepError(f"--state must be one of {list(STATES)}, got {self.state!r}")
        if self.perception not in PERCEPTIONS:
            raise SweepError(f"--perception must be one of {list(PERCEPTIONS)}, got {self.perception!r}")
        if self.max_speed is not None:
            try:
                self.max_speed = robot.check_trot_speed("--max-speed", self.max_speed)
            except ValueError as exc:
                raise SweepError(str(exc)) from None
        if self.scheduler is not None:
            if not isinstance(self.scheduler, str) or not SCHEDULER_ADDRESS.match(self.scheduler):
                raise SweepError(f"--scheduler must be a Dask scheduler address like tcp://HOST:8786, "
                                 f"got {self.scheduler!r}")
            if self.jobs != 1:
                raise SweepError(f"--jobs {self.jobs} with --scheduler: the cluster's workers set the "
                                 f"parallelism; give one of the two")
        if not isinstance(self.generator, GeneratorParams):
            raise SweepError(f"generator must be a GeneratorParams, got {self.generator!r}")
        self.out = Path(self.out)

    def meta(self) -> dict:
        """The sweep's key (what its rows depend on) and its digest."""
        gen = self.generator.as_dict()
        key = f"{self.generator.key()}-{self.state}" + ("" if self.perception == "map" else f"-{self.perception}")
        key += "" if self.max_speed is None else f"-v{self.max_speed:g}"
        return {"seed": self.seed, "state": self.state, "perception": self.perception, "max_speed": self.max_speed,
                "generator": gen, "key": key}


@dataclass(frozen=True)
class WorldTask:
    """One world for :func:`run_world`: picklable, with the scenario as YAML text (a remote
    worker need not see the client's files)."""

    index: int
    seed: int
    scenario_yaml: str
    out_dir: str
    state: str
    timeout: float
    keep_bag: bool
    run_id: str
    plots: bool = True


# ---- the task: one world in a child process -------------------------------------------

_RUNNING: dict[int, tuple[str, subprocess.Popen]] = {}    # pid -> (run id, process), in this process
_STOPPED: set[str] = set()                                # run ids told to stop
_LOCK = threading.Lock()


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)     # the child leads its own session: its whole group
    except ProcessLookupError:
        pass
    proc.wait()


def stop_run(run_id: str) -> int:
    """Kill the world processes of ``run_id`` in this process and start no more; returns how many."""
    with _LOCK:
        _STOPPED.add(run_id)
        procs = [p for rid, p in _RUNNING.values() if rid == run_id]
    for p in procs:
        _kill(p)
    return len(procs)


def _last_line(path: Path, limit: int = 300) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 8192))
            lines = [ln.strip() for ln in f.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][:limit] if lines else ""


def _result(status: str, reason: str, wall: float, summary=None, paths=None) -> dict:
    return {"status": status, "reason": reason, "task_wall_s": round(wall, 2), "summary": summary, "paths": paths}


def world_command(task: WorldTask, scenario_file: Path) -> list[str]:
    return [sys.executable, "-m", WORLD_MODULE, str(scenario_file), "--out", task.out_dir, "--state", task.state,
            "--parent-pid", str(os.getpid())] + ([] if task.keep_bag else ["--no-bag"]) \
        + ([] if task.plots else ["--no-plots"])


def run_world(task: WorldTask, command: list[str] | None = None) -> dict:
    """Run one world in a child process (module docstring): {status, reason, task_wall_s,
    summary (summary.json's mapping or None), paths (paths.json's or None)}. ``command``
    replaces the stack's command (tests: a child that crashes, hangs or writes a summary);
    it runs in the world's folder."""
    out = Path(task.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("summary.json", "paths.json"):     # a stale file must not pass for this run's
        (out / name).unlink(missing_ok=True)
    scenario_file = out / "scenario.yaml"
    scenario_file.write_text(task.scenario_yaml, encoding="utf-8")
    cmd = command or world_command(task, scenario_file)
    wall0 = time.monotonic()
    timed_out = False
    with open(out / "world.log", "w", encoding="utf-8") as log:
        with _LOCK:
            if task.run_id in _STOPPED:
                return _result("interrupted", "the sweep was interrupted", 0.0)
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    cwd=out, env=dict(os.environ, **CHILD_ENV), start_new_session=True)
            _RUNNING[proc.pid] = (task.run_id, proc)
        try:
            rc = proc.wait(timeout=task.timeout)
        except subprocess.TimeoutExpired:
            _kill(proc)
            rc, timed_out = proc.returncode, True
        finally:
            with _LOCK:
                _RUNNING.pop(proc.pid, None)
    wall = time.monotonic() - wall0
    if task.run_id in _STOPPED:
        return _result("interrupted", "the sweep was interrupted", wall)
    if timed_out:
        return _result("timeout", f"wall-clock timeout: killed after {task.timeout:.0f} s", wall)
    last = _last_line(out / "world.log")
    if rc != 0:
        how = f"killed by {signal.Signals(-rc).name}" if rc < 0 else f"exit code {rc}"
        return _result("failed", f"{how}: {last}" if last else how, wall)
    try:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return _result("failed", f"exit code 0 but no readable summary.json ({exc})", wall)
    try:
        paths = json.loads((out / "paths.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        paths = None
    return _result("ok", None, wall, summary, paths)


# ---- executors: local threads or a Dask cluster -------------------------------------------

class _Local:
    def __init__(self, jobs: int):
        self.pool = cf.ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="sweep-world")

    def run(self, runner, tasks):
        futures = {self.pool.submit(runner, t): t for t in tasks}
        for fut in cf.as_completed(futures):
            yield futures[fut], _outcome(fut)

    def stop(self, run_id: str) -> None:
        stop_run(run_id)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class _Dask:
    def __init__(self, address: str):
        try:
            import distributed
        except ImportError:
            raise SweepError(DASK_EXTRA) from None
        self.distributed = distributed
        try:
            self.client = distributed.Client(address, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {address}: cannot reach the Dask scheduler ({exc})") from None
        self.futures: dict = {}

    def run(self, runner, tasks):
        self.futures = {self.client.submit(runner, t, key=f"legged-nav-sweep-{t.run_id}-{t.index}", pure=False): t
                        for t in tasks}
        for fut in self.distributed.as_completed(list(self.futures)):
            yield self.futures[fut], _outcome(fut)

    def stop(self, run_id: str) -> None:
        self.client.cancel(list(self.futures))
        try:
            self.client.run(stop_run, run_id)     # the worlds in flight, on every worker
        except Exception:   # noqa: BLE001 - a worker gone already: nothing left to stop there
            pass

    def close(self) -> None:
        self.client.close()


def _outcome(future) -> dict:
    try:
        return future.result()
    except Exception as exc:   # noqa: BLE001 - the runner itself failed (a Dask worker lost, a bug): a failed row
        return _result("failed", f"the task failed: {type(exc).__name__}: {exc}", 0.0)


# ---- the sweep -----------------------------------------------------------------------------

def _scenario_of(raw: dict, options: SweepOptions) -> dict:
    """A world's scenario mapping with the sweep's ``perception`` and ``max_speed`` (the map's
    worlds at the default speed stay as generated)."""
    extra = {} if options.perception == "map" else {"perception": options.perception}
    if options.max_speed is not None:
        extra["max_speed"] = options.max_speed
    return {**raw, **extra}


def world_dir(out: Path, index: int) -> Path:
    return out / "worlds" / f"world_{index:03d}"


def _differences(old: dict, new: dict) -> list[str]:
    diffs = []
    for key in ("seed", "state", "perception", "max_speed"):
        if old.get(key, "map" if key == "perception" else None) != new[key]:
            diffs.append(f"{key} {old.get(key)!r} (now {new[key]!r})")
    og, ng = old.get("generator") or {}, new["generator"]
    for key in sorted(set(og) | set(ng)):
        if og.get(key) != ng.get(key):
            diffs.append(f"generator {key} {og.get(key)!r} (now {ng.get(key)!r})")
    return diffs


def _resume_rows(out: Path, meta: dict, worlds: int) -> list[dict]:
    """The rows of an earlier run of this sweep in ``out`` (module docstring); raises
    SweepError for a folder of another sweep."""
    meta_file, csv_file = out / "sweep.json", out / "results.csv"
    if meta_file.exists():
        try:
            old = json.loads(meta_file.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise SweepError(f"{meta_file}: not readable ({exc}); move the folder away or use another --out") from None
        diffs = _differences(old, meta)
        if diffs:
            raise SweepError(f"{out} holds a sweep made with other parameters: {'; '.join(diffs)}. Run with those "
                             f"parameters to resume it, or use another --out")
    rows = []
    if csv_file.exists():
        try:
            rows = report.read_csv(csv_file)
        except (OSError, ValueError) as exc:
            raise SweepError(f"cannot resume from {csv_file}: {exc}") from None
        other = sorted({(r.get("seed"), r.get("sweep_key")) for r in rows} - {(meta["seed"], meta["key"])},
                       key=str)
        if other:
            raise SweepError(f"{csv_file} holds rows of another sweep (seed, key: {other}; this sweep: "
                             f"{meta['seed']}, {meta['key']}); use another --out")
    (out / "sweep.json").write_text(json.dumps(dict(meta, worlds=max([worlds] + [r["world"] + 1 for r in rows])),
                                               indent=2) + "\n", encoding="utf-8")
    return rows


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f}s"
    if seconds < 3600:
        return f"{seconds / 60:.0f}m"
    return f"{int(seconds // 3600)}h{int(seconds % 3600 // 60):02d}m"


class Progress:
    """The progress line over the worlds (module docstring)."""

    def __init__(self, total: int, rows: dict, stream=None, quiet: bool = False):
        self.total, self.rows, self.quiet = total, rows, quiet
        self.stream = stream or sys.stdout
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0, self.finished = time.monotonic(), 0

    def line(self) -> str:
        done = sum(1 for i in self.rows if i < self.total)
        ok = sum(1 for i, r in self.rows.items() if i < self.total and r["status"] == "ok")
        filled = BAR_WIDTH * done // self.total
        eta = "?"
        if self.finished:
            eta = _duration((time.monotonic() - self.t0) / self.finished * (self.total - done))
        return (f"[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {done}/{self.total} ok {ok} failed {done - ok} "
                f"eta {eta if done < self.total else '0s'}")

    def show(self, finished: bool = False) -> None:
        self.finished += int(finished)
        if not self.quiet:
            self.stream.write(("\r\033[K" + self.line()) if self.tty else self.line() + "\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        if not self.quiet:
            self.stream.write(("\r\033[K" if self.tty else "") + text + "\n")
            self.stream.flush()

    def end(self) -> None:
        if self.tty and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()


def _timeout(options: SweepOptions, world: GeneratedWorld) -> float:
    if options.timeout is not None:
        return float(options.timeout)
    return TIMEOUT_BASE_S + TIMEOUT_PER_SIM_S * world.scenario.max_sim_time


def _row(world: GeneratedWorld, meta: dict, result: dict) -> dict:
    row = {"world": world.index, "seed": world.seed, "sweep_key": meta["key"], "status": result["status"],
           "reason": result["reason"], "task_wall_s": result["task_wall_s"]}
    row.update(world.parameters())
    for key, value in report.flatten(result.get("summary") or {}).items():
        row.setdefault(key, value)
    return row


def _load_paths(out: Path, index: int):
    try:
        return json.loads((world_dir(out, index) / "paths.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _write_results(out: Path, rows: dict, meta: dict, generator: dict) -> None:
    report.write_csv(out / "results.csv", list(rows.values()))
    report.write_json(out / "results.json", list(rows.values()), meta, generator)


def _executor(options: SweepOptions):
    return _Dask(options.scheduler) if options.scheduler else _Local(options.jobs)


class _Interrupt:
    """SIGTERM as KeyboardInterrupt while the sweep runs in the main thread (a kill is a Ctrl-C)."""

    def __enter__(self):
        self.saved = None
        if threading.current_thread() is threading.main_thread():
            self.saved = signal.signal(signal.SIGTERM, self._raise)
        return self

    @staticmethod
    def _raise(signum, frame):
        raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self.saved is not None:
            signal.signal(signal.SIGTERM, self.saved)
        return False


def sweep(options: SweepOptions, runner=run_world, stream=None) -> dict:
    """Run the sweep (module docstring). ``runner(task) -> result`` is :func:`run_world`
    unless a test gives another. Returns {out, rows, aggregate, generator, interrupted, ran}."""
    out = options.out
    out.mkdir(parents=True, exist_ok=True)
    worlds = generate_worlds(options.worlds, options.seed, options.generator)
    generator = regeneration_summary(worlds)
    meta = options.meta()
    rows = {r["world"]: r for r in _resume_rows(out, meta, options.worlds)}
    if options.retry_failed:
        rows = {i: r for i, r in rows.items() if r["status"] == "ok"}
    progress = Progress(options.worlds, rows, stream, options.quiet)
    by = ", ".join(f"{k} {v}" for k, v in generator["by_reason"].items()) or "none"
    progress.note(f"generator: {options.worlds} worlds of seed {options.seed}; {generator['regenerated_worlds']} "
                  f"drawn again, {generator['regenerations']} rejected draws ({by})")
    todo = [w for w in worlds if w.index not in rows]
    if rows:
        progress.note(f"resuming {out}: {len(rows)} worlds done in results.csv, {len(todo)} to run")
    run_id = uuid.uuid4().hex[:12]
    tasks = [WorldTask(w.index, w.seed, yaml.safe_dump(_scenario_of(w.raw, options), sort_keys=False),
                       str(world_dir(out, w.index)),
                       options.state, _timeout(options, w), options.keep_bags, run_id, options.plots) for w in todo]
    by_index = {w.index: w for w in worlds}
    interrupted, ran = False, 0
    progress.show()
    if tasks:
        executor = _executor(options)
        try:
            with _Interrupt():
                try:
                    for task, result in executor.run(runner, tasks):
                        if result["status"] == "interrupted":
                            continue
                        world = by_index[task.index]
                        rows[task.index] = _row(world, meta, result)
                        if result.get("paths") is not None:
                            path = world_dir(out, task.index) / "paths.json"
                            path.parent.mkdir(parents=True, exist_ok=True)
                            path.write_text(json.dumps(result["paths"]) + "\n", encoding="utf-8")
                        _write_results(out, rows, meta, generator)
                        ran += 1
                        if result["status"] != "ok":
                            progress.note(f"world {task.index}: {result['status']} ({result['reason']})")
                        progress.show(finished=True)
                except KeyboardInterrupt:
                    interrupted = True
                    progress.note(f"interrupted: stopping the worlds in flight; {len(rows)} of {options.worlds} "
                                  f"are in results.csv, the same command resumes")
                    executor.stop(run_id)
        finally:
            executor.close()
    progress.end()
    _write_results(out, rows, meta, generator)
    ordered = [rows.get(w.index) for w in worlds]
    report.write_report_md(out / "report.md", [r for r in rows.values()], meta, generator)
    report.worlds_figure(out / "worlds.png", [w.scenario for w in worlds],
                         [_load_paths(out, w.index) for w in worlds], ordered)
    return {"out": out, "rows": [rows[i] for i in sorted(rows)], "aggregate": report.aggregate(list(rows.values())),
            "generator": generator, "interrupted": interrupted, "ran": ran}
