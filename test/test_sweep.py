"""legged-nav sweep: the world generator, the results and report, resume, failed and timed-out
worlds (fast, with fake world runners), then the whole stack on two short worlds, locally
with two jobs and on a Dask LocalCluster of two workers (slow)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml

from legged_density_planner.common.scenario import parse_scenario
from legged_density_planner.planning.assumptions import violations
from legged_density_planner.stack import cli, sweep as sweeps, sweep_report as report, worlds as gen
from legged_density_planner.stack.worlds import GeneratorError, GeneratorParams

# Short, easy worlds for the closed-loop tests: one small disc near a 1.4-1.7 m walk.
SHORT = GeneratorParams(discs=(1, 1), radius=(0.1, 0.15), ring=(0.25, 0.3), goal_distance=(1.4, 1.7),
                        yaw_offset_deg=(-20.0, 20.0), lateral=0.6, sim_time_base=8.0, sim_time_per_metre=2.0)


# ---- generator ---------------------------------------------------------------------------

def test_a_world_depends_on_its_seed_and_index_only():
    a = gen.generate_world(7, 3)
    assert gen.generate_world(7, 3).raw == a.raw
    assert gen.generate_worlds(5, 7)[3].raw == a.raw          # the same whatever the number of worlds
    assert gen.generate_world(8, 3).raw != a.raw
    assert gen.generate_world(7, 4).raw != a.raw
    assert a.scenario.name == "sweep_s7_w003"


def test_every_world_keeps_the_assumptions_and_its_distributions():
    p = GeneratorParams()
    worlds = gen.generate_worlds(40, 11, p)
    counts = set()
    for w in worlds:
        s = w.scenario
        counts.add(len(s.obstacles))
        assert p.discs[0] <= len(s.obstacles) <= p.discs[1]
        assert not violations(s.planning_obstacles(), {"start": (s.start.x, s.start.y), "goal": s.goal})
        assert p.goal_distance[0] - 1e-3 <= w.goal_distance <= p.goal_distance[1] + 1e-3
        assert (s.start.x, s.start.y) == (0.0, 0.0)
        offset = math.degrees(math.remainder(s.start.yaw - math.atan2(s.goal[1], s.goal[0]), math.tau))
        assert p.yaw_offset_deg[0] - 0.1 <= offset <= p.yaw_offset_deg[1] + 0.1
        for ob in s.obstacles:
            assert p.radius[0] - 1e-3 <= ob.radius <= p.radius[1] + 1e-3
            assert p.ring[0] - 2e-3 <= ob.sensing_radius - ob.radius <= p.ring[1] + 2e-3
        assert s.max_sim_time == pytest.approx(p.sim_time_base + p.sim_time_per_metre * w.goal_distance, abs=2e-3)
        assert w.parameters()["min_sensing_gap_m"] > 0.0
        # the scenario file holds exactly the checked world
        again = parse_scenario(yaml.safe_load(yaml.safe_dump(w.raw)), "again")
        assert again == parse_scenario(w.raw, again.source)
    assert counts == {1, 2, 3, 4, 5}


def test_regeneration_is_counted_exactly():
    worlds = gen.generate_worlds(12, 5)
    redrawn = [w for w in worlds if w.regenerated]
    assert redrawn, "no world of seed 5 was drawn again: pick another seed for this test"
    w = max(redrawn, key=lambda w: w.regenerated)
    # replay the generator's stream: the rejected candidates are the count
    rng = gen.world_rng(w.seed, w.index)
    n = int(rng.integers(1, 6))
    rejected = 0
    while True:
        raw, _, _, discs = gen._draw(rng, n, GeneratorParams())
        if not violations(discs, {"start": (0.0, 0.0), "goal": (raw["goal"]["x"], raw["goal"]["y"])}):
            break
        rejected += 1
    assert rejected == w.regenerated
    assert sum(w.rejections.values()) >= w.regenerated      # a draw counts under each assumption it broke
    assert set(w.rejections) <= {"sensing_overlap", "start_in_sensing", "goal_in_sensing"}
    summary = gen.regeneration_summary(worlds)
    assert summary["regenerations"] == sum(x.regenerated for x in worlds)
    assert summary["regenerated_worlds"] == len(redrawn)
    assert summary["per_world"][str(w.index)] == w.regenerated
    assert f"regenerated {w.regenerated} times" in w.raw["description"]


def test_impossible_parameters_are_refused_after_a_bounded_number_of_tries():
    p = GeneratorParams(discs=(4, 4), radius=(1.0, 1.2), ring=(0.5, 0.6), goal_distance=(1.0, 1.5), max_tries=50)
    t0 = time.monotonic()
    with pytest.raises(GeneratorError, match=r"world 0 of seed 1: no world of 4 discs .* in 50 tries "
                                             r"\(rejections: goal_in_sensing \d+, sensing_overlap \d+"):
        gen.generate_worlds(3, 1, p)
    assert time.monotonic() - t0 < 10.0


@pytest.mark.parametrize("kwargs, message", [
    (dict(discs=(3, 1)), r"discs must have low <= high, got \(3, 1\)"),
    (dict(discs=(1.5, 2)), r"discs must be a pair of finite integers"),
    (dict(radius=(0.0, 0.3)), r"radius must be > 0, got \(0.0, 0.3\)"),
    (dict(ring=(0.2,)), r"ring must be a pair \[low, high\]"),
    (dict(lateral=-1.0), r"lateral must be a finite number >= 0, got -1.0"),
    (dict(max_tries=0), r"max_tries must be an integer >= 1, got 0"),
])
def test_bad_generator_parameters_name_the_field(kwargs, message):
    with pytest.raises(GeneratorError, match=message):
        GeneratorParams(**kwargs)


@pytest.mark.parametrize("kwargs, message", [
    (dict(worlds=0), r"--worlds must be an integer >= 1, got 0"),
    (dict(jobs=0), r"--jobs must be an integer >= 1, got 0"),
    (dict(seed=-1), r"--seed must be an integer >= 0, got -1"),
    (dict(timeout=0.0), r"--timeout must be a number of seconds > 0, got 0.0"),
    (dict(scheduler="localhost"), r"--scheduler must be a Dask scheduler address like tcp://HOST:8786, "
                                  r"got 'localhost'"),
    (dict(scheduler="tcp://h:8786", jobs=2), r"--jobs 2 with --scheduler"),
    (dict(state="truth"), r"--state must be one of"),
    (dict(max_speed=1.5), r"--max-speed 1.5 m/s is above what the trot supports: at most 1 m/s"),
])
def test_bad_sweep_options_name_the_option(tmp_path, kwargs, message):
    args = dict(worlds=2, seed=1, out=tmp_path)
    args.update(kwargs)
    with pytest.raises(sweeps.SweepError, match=message):
        sweeps.SweepOptions(**args)


def test_cli_refuses_bad_input_with_exit_2(tmp_path, capsys):
    assert cli.main(["sweep", "--worlds", "0", "--seed", "1", "--out", str(tmp_path)]) == 2
    assert "legged-nav sweep: --worlds must be an integer >= 1, got 0" in capsys.readouterr().err
    assert cli.main(["sweep", "--worlds", "2", "--seed", "1", "--out", str(tmp_path), "--goal-distance", "3", "1"]) == 2
    assert "goal_distance must have low <= high" in capsys.readouterr().err
    assert cli.main(["sweep", "--worlds", "2", "--seed", "1", "--out", str(tmp_path), "--scheduler", "nope"]) == 2
    assert "--scheduler must be a Dask scheduler address" in capsys.readouterr().err


def test_scheduler_without_dask_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)    # import distributed -> ImportError
    options = sweeps.SweepOptions(worlds=1, seed=1, out=tmp_path, scheduler="tcp://127.0.0.1:8786", quiet=True)
    with pytest.raises(sweeps.SweepError, match=r'the optional extra "sweep" of this package: pip install -e '
                                                r'"\.\[sweep\]"'):
        sweeps.sweep(options, runner=_fake_ok)


# ---- results and report from synthetic rows ------------------------------------------------

def _summary(world: int, **over) -> dict:
    s = {"scenario": f"w{world}", "stop_reason": "goal_reached", "reached_goal": True, "final_distance_m": 0.1,
         "goal": [2.0, 0.5], "min_clearance_m": 0.3 + 0.1 * world, "obstacle_contacts": 0, "fell": False,
         "sim_time_s": 8.0 + world, "wall_time_s": 30.0, "realtime_factor": 0.25, "tracking_rms_m": 0.02 * (world + 1),
         "timings": {"mpc_ms": {"median": 3.0, "p95": 5.0, "max": 9.0}, "wbc_ms": {"median": 1.0, "p95": None}},
         "estimation": {"position_error_m": {"rms": 0.01, "final": 0.02}, "velocity_error_m_s": {"rms": 0.05},
                        "samples": 100},
         "plots": ["a.png"], "bag": "/x/bag", "ros": {"discovery": "OFF", "domain_id": 3}}
    s.update(over)
    return s


def test_flatten_names_every_scalar():
    flat = report.flatten(_summary(0))
    assert flat["timings_mpc_ms_median"] == 3.0 and flat["timings_wbc_ms_p95"] is None
    assert flat["estimation_position_error_m_final"] == 0.02 and flat["estimation_samples"] == 100
    assert (flat["goal_0"], flat["goal_1"]) == (2.0, 0.5)
    assert flat["ros_discovery"] == "OFF"
    assert "plots" not in flat and "bag" not in flat and "plots_0" not in flat
    assert report.flatten({"a": {"b": float("nan")}, "c": float("inf")}) == {"a_b": None, "c": None}


def _rows():
    worlds = gen.generate_worlds(5, 2, SHORT)
    rows = []
    for w in worlds:
        base = {"world": w.index, "seed": 2, "sweep_key": "k", "task_wall_s": 40.0 + w.index, **w.parameters()}
        if w.index == 3:
            rows.append(dict(base, status="failed", reason="exit code 1: RuntimeError: boom"))
        elif w.index == 4:
            rows.append(dict(base, status="timeout", reason="wall-clock timeout: killed after 9 s"))
        else:
            fell = dict(fell=True, reached_goal=False, stop_reason="fell", obstacle_contacts=12)
            extra = fell if w.index == 2 else {}
            rows.append(dict(base, status="ok", reason=None, **report.flatten(_summary(w.index, **extra))))
    return worlds, rows


def test_aggregate_and_report_from_synthetic_rows(tmp_path):
    worlds, rows = _rows()
    a = report.aggregate(rows)
    assert (a["worlds"], a["completed"], a["failed"], a["timeout"]) == (5, 3, 1, 1)
    assert (a["succeeded"], a["falls"], a["worlds_with_contacts"], a["contact_steps"]) == (2, 1, 1, 12)
    assert a["success_rate"] == pytest.approx(0.4)
    d = a["distributions"]["min_clearance_m"]
    assert (d["n"], d["min"], d["median"], d["max"]) == (3, pytest.approx(0.3), pytest.approx(0.4), pytest.approx(0.5))
    assert d["p95"] == pytest.approx(0.49)          # linear interpolation between order statistics
    text = report.report_text(rows, {"seed": 2, "state": "estimated", "key": "k", "generator": SHORT.as_dict()},
                              gen.regeneration_summary(worlds))
    assert "**success** (reached the goal, not fallen; failed runs count as not reached): 2/5 (40 %)" in text
    assert "falls: 1/3 (33 %)" in text and "12 contact steps" in text
    assert "| min clearance to the discs (m) | 3 | 0.300 | 0.400 | 0.490 | 0.500 |" in text
    assert "| 3 | failed | exit code 1: RuntimeError: boom |" in text
    assert "| 4 | timeout | wall-clock timeout: killed after 9 s |" in text
    slowest = text.split("## Slowest worlds")[1].split("##")[0]
    assert slowest.index("| 4 | timeout") < slowest.index("| 3 | failed") < slowest.index("| 2 | ok")
    assert "## Generator" in text
    # the CSV gives the rows back, typed
    report.write_csv(tmp_path / "results.csv", rows)
    back = report.read_csv(tmp_path / "results.csv")
    assert [{k: v for k, v in r.items() if v is not None} for r in back] == \
           [{k: v for k, v in r.items() if v is not None} for r in rows]
    assert report.worlds_figure(tmp_path / "worlds.png", [w.scenario for w in worlds],
                                [{"plan": [[0, 0], [1, 1]], "walked": [[0, 0], [1, 1.1]]}] + [None] * 4,
                                rows).stat().st_size > 10_000


# ---- the sweep with fake world runners -------------------------------------------------------

FAKE_SUMMARY = ("import json; json.dump({'scenario': 'fake', 'stop_reason': 'goal_reached', 'reached_goal': True, "
                "'fell': False, 'obstacle_contacts': 0, 'min_clearance_m': 0.4, "
                "'timings': {'mpc_ms': {'median': 3.0}}}, open('summary.json', 'w')); "
                "json.dump({'plan': [[0, 0], [1, 0]], 'walked': [[0, 0], [1, 0.1]]}, open('paths.json', 'w'))")
OK = [sys.executable, "-c", FAKE_SUMMARY]
CRASH = [sys.executable, "-c", "import sys; print('starting'); raise RuntimeError('the bridge blew up')"]
KILLED = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"]
HANG = [sys.executable, "-c", "import time; time.sleep(120)"]
SILENT = [sys.executable, "-c", "pass"]


def _fake_ok(task):
    return sweeps.run_world(task, command=OK)


def _by_world(task):
    """World 1 crashes, 2 is killed by a signal, 3 hangs past its timeout, 4 exits without a
    summary, 5 raises in the runner itself; the others are fake successes."""
    if task.index == 5:
        raise RuntimeError("the runner broke")
    command = {1: CRASH, 2: KILLED, 3: HANG, 4: SILENT}.get(task.index, OK)
    return sweeps.run_world(task, command=command)


def _options(tmp_path, **kw):
    args = dict(worlds=4, seed=3, out=tmp_path / "sweep", generator=SHORT, quiet=True)
    args.update(kw)
    return sweeps.SweepOptions(**args)


def test_crashing_and_timing_out_worlds_are_failed_rows(tmp_path):
    t0 = time.monotonic()
    result = sweeps.sweep(_options(tmp_path, worlds=7, jobs=3, timeout=2.0), runner=_by_world)
    assert time.monotonic() - t0 < 60.0
    rows = {r["world"]: r for r in result["rows"]}
    assert sorted(rows) == list(range(7))
    assert [rows[i]["status"] for i in range(7)] == ["ok", "failed", "failed", "timeout", "failed", "failed", "ok"]
    assert rows[1]["reason"] == "exit code 1: RuntimeError: the bridge blew up"
    assert rows[2]["reason"] == "killed by SIGKILL"
    assert rows[3]["reason"] == "wall-clock timeout: killed after 2 s" and rows[3]["task_wall_s"] < 30.0
    assert rows[4]["reason"].startswith("exit code 0 but no readable summary.json")
    assert rows[5]["reason"] == "the task failed: RuntimeError: the runner broke"
    assert rows[0]["reached_goal"] is True and rows[0]["timings_mpc_ms_median"] == 3.0
    assert rows[0]["n_discs"] == 1 and rows[0]["reason"] is None
    out = tmp_path / "sweep"
    text = (out / "report.md").read_text()
    assert "2/7 (29 %)" in text and "the bridge blew up" in text and "killed after 2 s" in text
    data = json.loads((out / "results.json").read_text())
    assert len(data["rows"]) == 7 and data["generator"]["worlds"] == 7 and data["sweep"]["seed"] == 3
    assert (out / "worlds.png").stat().st_size > 10_000
    assert json.loads((out / "worlds" / "world_000" / "paths.json").read_text())["plan"] == [[0, 0], [1, 0]]
    assert "the bridge blew up" in (out / "worlds" / "world_001" / "world.log").read_text()


class _Counting:
    """A fake runner that records the worlds it was given (in this process: threads)."""

    def __init__(self, stop_at=None):
        self.seen, self.stop_at = [], stop_at

    def __call__(self, task):
        self.seen.append(task.index)
        if task.index == self.stop_at:
            raise KeyboardInterrupt        # as Ctrl-C arriving while this world runs
        return _fake_ok(task)


def test_a_sweep_resumes_from_results_csv(tmp_path):
    first = _Counting()
    sweeps.sweep(_options(tmp_path, worlds=3), runner=first)
    assert sorted(first.seen) == [0, 1, 2]
    more = _Counting()
    result = sweeps.sweep(_options(tmp_path, worlds=5, jobs=2), runner=more)      # two more worlds
    assert sorted(more.seen) == [3, 4] and result["ran"] == 2
    csv_file = tmp_path / "sweep" / "results.csv"
    rows = report.read_csv(csv_file)
    report.write_csv(csv_file, [r for r in rows if r["world"] != 1])        # as if world 1 had never finished
    again = _Counting()
    sweeps.sweep(_options(tmp_path, worlds=5), runner=again)
    assert again.seen == [1]
    assert [r["world"] for r in report.read_csv(csv_file)] == [0, 1, 2, 3, 4]


def test_an_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path):
    stop = _Counting(stop_at=2)
    result = sweeps.sweep(_options(tmp_path, worlds=4), runner=stop)
    assert result["interrupted"] and [r["world"] for r in result["rows"]] == [0, 1]
    assert (tmp_path / "sweep" / "report.md").exists()
    rest = _Counting()
    result = sweeps.sweep(_options(tmp_path, worlds=4), runner=rest)
    assert sorted(rest.seen) == [2, 3] and not result["interrupted"]
    assert [r["world"] for r in result["rows"]] == [0, 1, 2, 3]


def test_failed_rows_stay_unless_retried(tmp_path):
    sweeps.sweep(_options(tmp_path, worlds=3, timeout=2.0), runner=_by_world)       # worlds 1 and 2 fail
    again = _Counting()
    sweeps.sweep(_options(tmp_path, worlds=3), runner=again)
    assert again.seen == []
    sweeps.sweep(_options(tmp_path, worlds=3, retry_failed=True), runner=again)
    assert sorted(again.seen) == [1, 2]
    assert all(r["status"] == "ok" for r in report.read_csv(tmp_path / "sweep" / "results.csv"))


def test_resuming_into_another_sweeps_folder_is_refused(tmp_path):
    sweeps.sweep(_options(tmp_path, worlds=2), runner=_fake_ok)
    with pytest.raises(sweeps.SweepError, match=r"holds a sweep made with other parameters: seed 3 \(now 4\)"):
        sweeps.sweep(_options(tmp_path, worlds=2, seed=4), runner=_fake_ok)
    other = GeneratorParams(**dict(SHORT.as_dict(), goal_distance=(2.0, 3.0)))
    with pytest.raises(sweeps.SweepError, match=r"generator goal_distance \[1.4, 1.7\] \(now \[2.0, 3.0\]\)"):
        sweeps.sweep(_options(tmp_path, worlds=2, generator=other), runner=_fake_ok)
    with pytest.raises(sweeps.SweepError, match=r"state 'estimated' \(now 'ground_truth'\)"):
        sweeps.sweep(_options(tmp_path, worlds=2, state="ground_truth"), runner=_fake_ok)
    with pytest.raises(sweeps.SweepError, match=r"max_speed None \(now 1.0\)"):
        sweeps.sweep(_options(tmp_path, worlds=2, max_speed=1.0), runner=_fake_ok)


def test_a_sweeps_max_speed_goes_into_every_worlds_scenario(tmp_path):
    seen = []

    def runner(task):
        seen.append(parse_scenario(yaml.safe_load(task.scenario_yaml)).max_speed)
        return _fake_ok(task)
    sweeps.sweep(_options(tmp_path, worlds=2, max_speed=1.0), runner=runner)
    assert seen == [1.0, 1.0]
    sweeps.sweep(_options(tmp_path / "default", worlds=1), runner=lambda task: (seen.append(
        parse_scenario(yaml.safe_load(task.scenario_yaml)).max_speed), _fake_ok(task))[1])
    assert seen[-1] is None


HANG_WITH_PID = [sys.executable, "-c", "import os, time; open('pid', 'w').write(str(os.getpid())); time.sleep(120)"]


def _hang(task):
    return sweeps.run_world(task, command=HANG_WITH_PID)


def _terminate_when_started(pid_files, deadline_s: float = 60.0) -> threading.Thread:
    """SIGTERM to this process (as `kill` would) once every world process has started."""
    def watch():
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            if all(p.exists() and p.read_text() for p in pid_files):
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.1)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def _assert_dead(pid_files):
    for p in pid_files:
        pid = int(p.read_text())
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            pytest.fail(f"world process {pid} still runs after the sweep was stopped")


def _stopped_sweep(tmp_path, **kw):
    out = tmp_path / "sweep"
    pids = [sweeps.world_dir(out, i) / "pid" for i in range(2)]
    watcher = _terminate_when_started(pids)
    t0 = time.monotonic()
    result = sweeps.sweep(_options(tmp_path, worlds=3, timeout=100.0, **kw), runner=_hang)
    watcher.join()
    assert result["interrupted"] and result["rows"] == [] and time.monotonic() - t0 < 60.0
    _assert_dead(pids)
    assert report.read_csv(out / "results.csv") == []


def test_sigterm_stops_the_worlds_in_flight(tmp_path):
    _stopped_sweep(tmp_path, jobs=2)


def test_stopping_a_dask_sweep_kills_the_worlds_on_the_workers(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the optional extra 'sweep' (dask[distributed]) is "
                                                            "not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) \
            as cluster:
        _stopped_sweep(tmp_path, scheduler=cluster.scheduler_address)


def test_progress_line():
    rows = {0: {"status": "ok"}, 1: {"status": "failed"}}
    p = sweeps.Progress(4, rows, stream=open(os.devnull, "w"))
    assert p.line() == "[##########..........] 2/4 ok 1 failed 1 eta ?"
    p.finished = 2
    assert p.line().startswith("[##########..........] 2/4 ok 1 failed 1 eta ")


# ---- the whole stack (slow) --------------------------------------------------------------------

SHORT_ARGS = ["--discs", "1", "1", "--radius", "0.1", "0.15", "--ring", "0.25", "0.3", "--goal-distance", "1.4", "1.7",
              "--yaw-offset-deg", "-20", "20", "--lateral", "0.6", "--sim-time-base", "8", "--sim-time-per-metre", "2"]


def _check_walked(out, rows):
    assert [r["status"] for r in rows] == ["ok", "ok"], [r.get("reason") for r in rows]
    for r in rows:
        assert r["reached_goal"] is True and r["fell"] is False and r["obstacle_contacts"] == 0, r
        assert r["ros_discovery"] == "OFF"
        paths = json.loads((out / "worlds" / f"world_{r['world']:03d}" / "paths.json").read_text())
        assert len(paths["plan"]) >= 2 and len(paths["walked"]) >= 10
        assert math.dist(paths["walked"][-1], (r["goal_0"], r["goal_1"])) < 0.3
    assert (out / "worlds.png").stat().st_size > 10_000
    assert "2/2 (100 %)" in (out / "report.md").read_text()


# Sim: two generated worlds of 1.4-1.7 m, each walked to its goal.
@pytest.mark.slow
def test_sweep_of_two_short_worlds_with_two_jobs(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "legged_density_planner.stack.cli", "sweep", "--worlds", "2", "--seed", "1",
           "--out", str(out), "--jobs", "2", "--no-plots"] + SHORT_ARGS
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "[####################] 2/2 ok 2 failed 0" in proc.stdout
    rows = report.read_csv(out / "results.csv")
    _check_walked(out, rows)
    assert rows[0]["ros_domain_id"] != rows[1]["ros_domain_id"]        # leased apart (they ran at once)
    assert (out / "worlds" / "world_000" / "bag" / "metadata.yaml").exists()
    assert not list((out / "worlds").glob("*/*.png"))                  # --no-plots (the grid is drawn)
    # a second run of the same command finds every world done
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "2 worlds done in results.csv, 0 to run" in proc.stdout


# Sim: two generated worlds of 1.4-1.7 m, each walked to its goal.
@pytest.mark.slow
def test_sweep_on_a_dask_cluster_of_two_workers(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the optional extra 'sweep' (dask[distributed]) is "
                                                            "not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) \
            as cluster:
        options = sweeps.SweepOptions(worlds=2, seed=2, out=tmp_path / "dask", scheduler=cluster.scheduler_address,
                                      generator=SHORT, keep_bags=False, plots=False, quiet=True)
        result = sweeps.sweep(options)
    _check_walked(tmp_path / "dask", result["rows"])
    assert not (tmp_path / "dask" / "worlds" / "world_000" / "bag").exists()     # --no-bags
