"""What `ros2 run legged_density_planner <executable>` does on a ROS 2 install.

colcon (colcon-core + colcon-ros from PyPI) builds the package into a temporary
folder, once per session; the generated setup script sets AMENT_PREFIX_PATH;
ament_index_python resolves the package prefix; every console script of setup.py is
under lib/legged_density_planner/. Each node executable is started alone (in a domain
of its own), must come up (advertise one of its topics) and exit cleanly on SIGTERM;
the bridge started with --ros-args -p ... must publish /clock to the stand controller.
Multi-process, so DDS discovery is limited to this host with unique domain ids.
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_jit import KERNEL_MODULES

# slow (a colcon build); one xdist group, so that the session fixture builds it on one worker only
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("colcon_install")]

REPO = Path(__file__).resolve().parent.parent
EXECUTABLES = re.findall(r'"([\w-]+) = [\w.]+:\w+"', (REPO / "setup.py").read_text(encoding="utf-8"))
# how each node executable, started alone, shows it is up: (arguments, "publisher" or
# "subscriber", topic). The bridge runs realtime, which stands still until a first command.
COMES_UP = {
    "density_planner_node": ([], "publisher", "/plan"),
    "mujoco_bridge_node": (["--ros-args", "-p", "mode:=realtime"], "publisher", "/clock"),
    "stand_node": ([], "publisher", "/joint_command"),
    "body_planner_node": ([], "publisher", "/body_reference"),
    "centroidal_nmpc_node": ([], "publisher", "/mpc/solution"),
    "wbc_node": ([], "publisher", "/joint_command"),
    "state_estimator_node": ([], "publisher", "/odom"),
    "obstacle_mapper_node": ([], "subscriber", "/scan"),
    "bag_recorder_node": (["{tmp}/bag"], "subscriber", "/odom"),
    "control_loop_node": ([], "publisher", "/clock"),     # bridge + WBC, waiting for an NMPC process
}
CLI = "legged-nav"


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory):
    base = tmp_path_factory.mktemp("colcon")
    colcon = Path(sys.executable).parent / "colcon"
    result = subprocess.run(
        [str(colcon), "build", "--base-paths", str(REPO), "--build-base", str(base / "build"),
         "--install-base", str(base / "install")],
        cwd=base, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    # what `source install/setup.sh` puts into the environment
    env_dump = subprocess.run(["sh", "-c", f". {base / 'install' / 'setup.sh'} && env"],
                              capture_output=True, text=True, check=True).stdout
    env = dict(line.split("=", 1) for line in env_dump.splitlines() if "=" in line)
    # an installed copy has its own numba cache: the build copies the one `make deps` warmed in
    # the tree (setup.py), and what it lacks (a kernel edited since) is compiled here once, as a
    # user's first start after a build does (README "Kernels"), instead of by every node at once
    code = ("import importlib, sys; from legged_density_planner.common.jit import cache_counts;"
            "mods = [importlib.import_module(m) for m in sys.argv[1:]];"
            "print(*cache_counts(*[k for m in mods for k in m.KERNELS]), *[m.__file__ for m in mods])")
    modules = list(KERNEL_MODULES)
    warm = subprocess.run([sys.executable, "-c", code, *modules], cwd=base, env=env, capture_output=True, text=True,
                          timeout=600)
    assert warm.returncode == 0, warm.stderr
    again = subprocess.run([sys.executable, "-c", code, *modules], cwd=base, env=env, capture_output=True,
                           text=True, timeout=600, check=True).stdout.split()
    assert int(again[1]) == 0 and all(f.startswith(str(base / "install")) for f in again[2:]), \
        f"the installed kernels compiled again, or are not the installed ones: hits, misses, files {again}"
    return base / "install", env


def test_ament_index_resolves_every_executable(colcon_install, monkeypatch):
    install, env = colcon_install
    monkeypatch.setenv("AMENT_PREFIX_PATH", env["AMENT_PREFIX_PATH"])
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    prefix = Path(get_package_prefix("legged_density_planner"))
    assert prefix == install / "legged_density_planner"
    for exe in EXECUTABLES:
        path = prefix / "lib" / "legged_density_planner" / exe
        assert path.is_file() and os.access(path, os.X_OK), path
    share = Path(get_package_share_directory("legged_density_planner"))
    assert (share / "package.xml").is_file()
    assert (share / "config" / "bridge.yaml").is_file()
    assert (share / "config" / "scenarios" / "paper_two_obstacles.yaml").is_file()
    assert (share / "urdf" / "go1_mujoco.yaml").is_file()


def test_ros2_run_bridge_publishes(colcon_install, tmp_path, monkeypatch):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    install, env = colcon_install
    domain = str(100 + os.getpid() % 100)
    env = dict(env, ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    from ament_index_python.packages import get_package_prefix

    monkeypatch.setenv("AMENT_PREFIX_PATH", env["AMENT_PREFIX_PATH"])
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    lib = Path(get_package_prefix("legged_density_planner")) / "lib" / "legged_density_planner"
    # run from elsewhere, so the installed share folder (not the source tree) is used; the
    # realtime clock starts with the first command, which the stand controller sends
    proc = subprocess.Popen([str(lib / "mujoco_bridge_node"), "--ros-args", "-p", "mode:=realtime",
                             "-p", "control_rate:=200.0", "-p", "scenario:=paper_single_obstacle"],
                            env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    stand = subprocess.Popen([str(lib / "stand_node")], env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    context = Context()
    try:
        rclpy.init(context=context)
        node = Node("ros2_run_probe", context=context)
        stamps = []
        node.create_subscription(Clock, "/clock", lambda m: stamps.append(m.clock.sec + m.clock.nanosec * 1e-9), 10)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        # /clock stands at 0 until the stand node's first command (its start-up may take seconds
        # beside the other worker): wait for the clock to move, then for 50 stamps
        deadline = time.monotonic() + 60
        while not (len(stamps) >= 50 and stamps[-1] > 0.0) and time.monotonic() < deadline and proc.poll() is None:
            ex.spin_once(timeout_sec=0.1)
        assert len(stamps) >= 50, f"no /clock from the node; its output:\n{_output(proc)}"
        assert stamps[-1] > stamps[0], f"the clock never started: {len(stamps)} stamps of {stamps[0]}"
        ex.remove_node(node)
        node.destroy_node()
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
        for p in (stand, proc):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    assert proc.returncode == 0 and stand.returncode == 0      # SIGTERM is a clean exit


def test_bad_parameter_on_the_command_line_is_named(colcon_install, tmp_path):
    install, env = colcon_install
    exe = install / "legged_density_planner" / "lib" / "legged_density_planner" / "mujoco_bridge_node"
    env = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    result = subprocess.run([str(exe), "--ros-args", "-p", "mode:=warp"], env=env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode != 0
    assert "mode" in result.stdout + result.stderr and "warp" in result.stdout + result.stderr


def test_every_console_script_is_checked():
    assert len(EXECUTABLES) >= 8 and set(EXECUTABLES) == set(COMES_UP) | {CLI}


def test_cli_help(colcon_install, tmp_path):
    install, env = colcon_install
    exe = install / "legged_density_planner" / "lib" / "legged_density_planner" / CLI
    result = subprocess.run([str(exe), "--help"], env=dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"), cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "usage: legged-nav" in result.stdout


def test_every_node_executable_comes_up_alone_and_stops_on_sigterm(colcon_install, tmp_path, monkeypatch):
    """All started at once, each in its own domain; a probe per domain sees its endpoint."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from ament_index_python.packages import get_package_prefix

    install, env = colcon_install
    monkeypatch.setenv("AMENT_PREFIX_PATH", env["AMENT_PREFIX_PATH"])
    lib = Path(get_package_prefix("legged_density_planner")) / "lib" / "legged_density_planner"   # as ros2 run
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    base = 100 + (os.getpid() % 10) * 10            # 100-199, as the other multi-process tests
    procs, probes, logs = {}, {}, {}
    try:
        for k, (exe, (args, _, _)) in enumerate(sorted(COMES_UP.items())):
            domain = base + k
            logs[exe] = open(tmp_path / f"{exe}.log", "w+")
            procs[exe] = subprocess.Popen(
                [str(lib / exe), *(a.format(tmp=tmp_path) for a in args)], cwd=tmp_path,
                env=dict(env, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                         PYTHONUNBUFFERED="1"),
                stdout=logs[exe], stderr=subprocess.STDOUT)
            context = Context()
            rclpy.init(context=context, domain_id=domain)
            probes[exe] = (context, Node("ros2_run_probe", context=context))

        def up(exe):
            _, kind, topic = COMES_UP[exe]
            node = probes[exe][1]
            return (node.count_publishers(topic) if kind == "publisher" else node.count_subscribers(topic)) > 0

        waiting = set(COMES_UP)
        deadline = time.monotonic() + 240
        while waiting and time.monotonic() < deadline:
            waiting = {exe for exe in waiting if not up(exe) and procs[exe].poll() is None}
            time.sleep(0.2)
        not_up = {exe: _log(logs[exe]) for exe in COMES_UP if not up(exe)}
        assert not not_up, f"not up: {sorted(not_up)}; their output:\n" + "\n".join(
            f"--- {exe}\n{text}" for exe, text in not_up.items())
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for exe, proc in procs.items():
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for context, node in probes.values():
            node.destroy_node()
            rclpy.shutdown(context=context)
    codes = {exe: proc.returncode for exe, proc in procs.items()}
    assert all(code == 0 for code in codes.values()), (codes, {e: _log(logs[e]) for e, c in codes.items() if c})
    assert (tmp_path / "bag" / "metadata.yaml").is_file()          # the recorder finished its bag
    for log in logs.values():
        log.close()


def _log(file) -> str:
    file.flush()
    file.seek(0)
    return file.read()[-3000:]


def _output(proc):
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


