"""Start the same multi-process run again and again and count the starts that hang at t = 0.

Each start is ``legged-nav run SCENARIO --processes --max-sim-time S --no-bag --quiet``
(plus ``--separate-wbc`` / ``--mode realtime`` as asked) with a wall-time limit; a start
that has not ended within it is killed and counted as hung, and its node logs are kept.
``--parallel 2`` runs two starts at a time (a loaded machine, as the suite's two workers).

    .venv/bin/python benchmarks/start_repeat.py [--runs 50] [--separate-wbc] [--mode realtime]
Writes benchmarks/results/start_repeat_<mode>[_separate_wbc].json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def one_start(k: int, args, keep: Path) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"start{k}-"))
    cmd = [str(Path(sys.executable).parent / "legged-nav"), "run", args.scenario, "--processes",
           "--max-sim-time", str(args.sim_time), "--no-bag", "--out", str(out / "run"), "--mode", args.mode]
    if args.separate_wbc:
        cmd.append("--separate-wbc")
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                            start_new_session=True)
    try:
        text, _ = proc.communicate(timeout=args.timeout)
        hung = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        text, _ = proc.communicate()
        hung = True
    wall = time.monotonic() - t0
    summary = out / "run" / "summary.json"
    sim = json.loads(summary.read_text()).get("sim_time_s") if summary.exists() else None
    # legged-nav run exits 1 when the goal is not reached (here: the sim time is up), 2 on an error
    ok = not hung and sim is not None and sim >= args.sim_time - 0.01
    row = {"start": k, "hung": hung, "ran": ok, "rc": proc.returncode, "wall_s": round(wall, 1), "sim_time_s": sim}
    if not ok:
        dest = keep / f"start{k}"
        if (out / "run").exists():
            shutil.copytree(out / "run", dest, dirs_exist_ok=True)
        else:
            dest.mkdir(parents=True, exist_ok=True)
        (dest / "stdout.txt").write_text(text)
        row["kept"] = str(dest)
    shutil.rmtree(out, ignore_errors=True)
    print(f"start {k}: {'HUNG' if hung else ('ran' if ok else 'FAILED rc ' + str(proc.returncode))} in {wall:.1f} s, "
          f"sim {sim}", flush=True)
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper_two_obstacles")
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--parallel", type=int, default=1)
    parser.add_argument("--sim-time", type=float, default=0.5)
    parser.add_argument("--timeout", type=float, default=90.0, help="wall s after which a start counts as hung")
    parser.add_argument("--separate-wbc", action="store_true")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--keep", default=str(RESULTS_DIR / "start_repeat_logs"))
    args = parser.parse_args(argv)
    info = machine_info()
    keep = Path(args.keep)
    with ThreadPoolExecutor(args.parallel) as pool:
        rows = list(pool.map(lambda k: one_start(k, args, keep), range(args.runs)))
    hung = [r for r in rows if r["hung"]]
    failed = [r for r in rows if not r["hung"] and not r["ran"]]
    walls = sorted(r["wall_s"] for r in rows if not r["hung"])
    print_table(["starts", "hung", "failed", "median wall s"],
                [[len(rows), len(hung), len(failed), walls[len(walls) // 2] if walls else None]],
                title=f"{args.scenario} --processes{' --separate-wbc' if args.separate_wbc else ''} --mode {args.mode}, "
                      f"{args.parallel} at a time")
    name = f"start_repeat_{args.mode}{'_separate_wbc' if args.separate_wbc else ''}.json"
    write_json(RESULTS_DIR / name, {"benchmark": "start_repeat", **info, "args": vars(args),
                                                    "starts": len(rows), "hung": len(hung), "failed": len(failed),
                                                    "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
