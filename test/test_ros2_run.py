"""What `ros2 run legged_density_planner mujoco_bridge_node` does on a ROS 2 install.

colcon (colcon-core + colcon-ros from PyPI) builds the package into a temporary
folder; the generated setup script sets AMENT_PREFIX_PATH; ament_index_python
resolves the package prefix; the executable under lib/legged_density_planner/ is
started with --ros-args -p ... and must publish. Multi-process, so DDS discovery
is limited to this host with a unique domain id.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
EXECUTABLES = ["mujoco_bridge_node", "stand_node", "density_planner_node", "centroidal_nmpc_node", "wbc_node",
               "legged-nav"]


@pytest.fixture(scope="module")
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
        deadline = time.monotonic() + 60
        while len(stamps) < 50 and time.monotonic() < deadline and proc.poll() is None:
            ex.spin_once(timeout_sec=0.1)
        assert len(stamps) >= 50, f"no /clock from the node; its output:\n{_output(proc)}"
        assert stamps[-1] > stamps[0]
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


def _output(proc):
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


