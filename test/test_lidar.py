"""The simulated trunk lidar (mujoco_bridge.lidar) against geometry, its noise, the bridge's /scan
and the base -> lidar transform."""

import math

import mujoco
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu, JointState, LaserScan

from legged_density_planner.common import robot, tf_tree
from legged_density_planner.common.interfaces import JointCommand
from legged_density_planner.common.lidar import LIDAR_FRAME, LidarSpec
from legged_density_planner.common.rotations import rpy_to_matrix
from legged_density_planner.ros import codec as ros_codec, params, topics
from legged_density_planner.ros.qos import RELIABLE
from legged_density_planner.ros.spin import spin_until_idle
from legged_density_planner.stack import transforms as tf
from mujoco_bridge import model as mjmodel
from mujoco_bridge.bridge_node import MujocoBridgeNode
from mujoco_bridge.lidar import SimLidar
from mujoco_bridge.sim import Go1Sim
from mujoco_bridge.stand import StandController
from ros_helpers import StandCommander, spin_until

NOISE_FREE = {"noise_near": 0.0, "noise_far": 0.0}
CYLINDERS = [(3.0, 0.5, 0.5), (-2.0, 2.5, 0.4), (1.0, -3.0, 0.8), (-4.0, -2.0, 0.3), (5.5, -3.5, 1.0),
             (0.5, 6.0, 0.6), (-7.0, 4.0, 1.2), (8.0, 5.0, 0.7)]
FL_FOLDED_UP = {1: 3.0, 2: -2.8}     # FL thigh, calf (rad): the leg folded up over the trunk, into the beam plane


def place(sim: Go1Sim, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, pitch: float = 0.0, joints=None) -> None:
    """The base at (x, y) at the stance height with this yaw and pitch (nose down for pitch > 0),
    the joints (default the stance), and MuJoCo's kinematics of that pose."""
    height, stand = robot.nominal_stand()
    d, r = sim.data, sim.ix.root_qpos
    d.qpos[r:r + 3] = x, y, height
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rpy_to_matrix([0.0, pitch, yaw]).ravel())
    d.qpos[r + 3:r + 7] = quat
    d.qpos[sim.ix.qpos] = stand if joints is None else joints
    mujoco.mj_forward(sim.model, d)


def ray_circles(origin, directions, cylinders, spec: LidarSpec) -> np.ndarray:
    """The ranges geometry says for level beams: the nearest ray-circle intersection ahead of
    the origin, +inf without one or beyond range_max, -inf closer than range_min."""
    o = np.asarray(origin, float)[:2]
    d = np.asarray(directions, float)[:, :2]
    best = np.full(len(d), math.inf)
    for cx, cy, r in cylinders:
        f = o - (cx, cy)
        b = d @ f
        disc = b * b - (f @ f - r * r)
        root = np.sqrt(np.maximum(disc, 0.0))
        t = np.where(-b - root >= 0.0, -b - root, -b + root)      # from inside: the exit
        t = np.where((disc >= 0.0) & (t >= 0.0), t, math.inf)
        best = np.minimum(best, t)
    out = np.where(best > spec.range_max, math.inf, best)
    return np.where(out < spec.range_min, -math.inf, out)


def assert_same_ranges(got, expected, atol=1e-6):
    got, expected = np.asarray(got), np.asarray(expected)
    np.testing.assert_array_equal(np.isposinf(got), np.isposinf(expected))
    np.testing.assert_array_equal(np.isneginf(got), np.isneginf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], atol=atol, rtol=0)


# ---- the geometry -----------------------------------------------------------------------------
def test_noise_free_ranges_are_the_ray_circle_intersections_at_random_poses():
    sim = Go1Sim(obstacles=CYLINDERS)
    spec = LidarSpec(**NOISE_FREE)
    lidar = SimLidar(sim.model, spec, seed=0)
    rng = np.random.default_rng(24)
    poses, finite = 0, 0
    while poses < 20:
        x, y = rng.uniform(-6.0, 6.0, 2)
        if any(math.hypot(x - cx, y - cy) < r + 0.6 for cx, cy, r in CYLINDERS):
            continue        # the robot stands clear of every obstacle
        yaw = rng.uniform(-math.pi, math.pi)
        place(sim, x, y, yaw)
        ranges = lidar.scan(sim.data).copy()
        origin, R = spec.sensor_pose(sim.data.qpos[:3], [*sim.data.qpos[4:7], sim.data.qpos[3]])
        np.testing.assert_allclose(lidar.sensor_pose(sim.data)[0], origin, atol=1e-12)
        assert_same_ranges(ranges, ray_circles(origin, spec.directions() @ R.T, CYLINDERS, spec))
        poses += 1
        finite += int(np.isfinite(ranges).sum())
    assert finite > 20 * spec.beams * 0.2         # the cylinders fill a good part of every scan
    assert lidar.scans == 20


@pytest.mark.parametrize("case", ["mount inside the trunk", "mount in the legs' plane", "a leg folded up"])
def test_the_robot_itself_is_never_seen(case):
    """Poses whose beams cross the robot's own geoms (as a ray cast against every geom group
    shows): the lidar sees only the world, as if the robot were not there."""
    sim = Go1Sim(obstacles=CYLINDERS[:3])
    joints = robot.nominal_stand()[1].copy()
    mount = {"mount inside the trunk": [0.0, 0.0, 0.0], "mount in the legs' plane": [0.05, 0.0, -0.1],
             "a leg folded up": [0.2, 0.0, 0.1]}[case]
    if case == "a leg folded up":
        for i, q in FL_FOLDED_UP.items():
            joints[i] = q
    spec = LidarSpec(mount_xyz=mount, **NOISE_FREE)
    place(sim, 0.0, 0.0, 0.0, joints=joints)
    every_group = SimLidar(sim.model, spec)
    every_group.geomgroup[:] = 1
    _, geoms = every_group.true_ranges(sim.data)
    robot_hits = np.isin(geoms, sim.ix.robot_geoms)
    assert robot_hits.sum() >= 20, "the beams must cross the robot for this test to mean anything"
    lidar = SimLidar(sim.model, spec)
    ranges = lidar.scan(sim.data)
    origin, R = lidar.sensor_pose(sim.data)
    assert_same_ranges(ranges, ray_circles(origin, spec.directions() @ R.T, CYLINDERS[:3], spec))
    assert not np.isin(lidar.true_ranges(sim.data)[1], sim.ix.robot_geoms).any()


def test_a_geom_group_with_robot_geoms_is_refused():
    sim = Go1Sim()
    with pytest.raises(ValueError, match="moving bodies"):
        SimLidar(sim.model, LidarSpec(), geom_group=mjmodel.ROBOT_GEOM_GROUP)


@pytest.mark.parametrize("pitch_deg", [3.0, 5.0])
def test_floor_returns_when_pitched_down_where_geometry_puts_them(pitch_deg):
    sim = Go1Sim()
    spec = LidarSpec(**NOISE_FREE)
    lidar = SimLidar(sim.model, spec)
    pitch = math.radians(pitch_deg)
    place(sim, pitch=pitch)
    ranges = lidar.scan(sim.data)
    origin, R = lidar.sensor_pose(sim.data)
    h = origin[2]
    a = spec.angles()
    down = np.cos(a) * math.sin(pitch)               # the beams' downward slope
    with np.errstate(divide="ignore"):
        expected = np.where(down > 0.0, h / np.where(down > 0.0, down, 1.0), math.inf)
    hit = origin + expected[:, None] * (spec.directions() @ R.T)
    half = np.array(mjmodel.load_settings()["scene"]["floor_size"][:2])
    off_floor = np.any(np.abs(np.nan_to_num(hit[:, :2], posinf=1e9, neginf=-1e9)) > half, axis=1)
    expected = np.where((expected > spec.range_max) | off_floor, math.inf, expected)
    assert_same_ranges(ranges, expected)
    mid = spec.beams // 2
    assert a[mid] == pytest.approx(0.0, abs=1e-12)
    # the middle beam: the floor at height / tan(pitch) ahead of the sensor
    assert ranges[mid] * math.cos(pitch) == pytest.approx(h / math.tan(pitch), abs=1e-6)
    assert np.isposinf(ranges[np.cos(a) <= 0.0]).all()      # the beams behind rise: no return
    assert np.isfinite(ranges).sum() > 100


def test_no_return_reads_plus_inf_and_too_close_minus_inf():
    spec = LidarSpec(**NOISE_FREE)
    sx = spec.mount_xyz[0]
    # ahead: a cylinder 5 cm from the sensor; to the left one 29.5 m off; to the right one at 30.5 m
    cylinders = [(sx + 0.05 + 0.3, 0.0, 0.3), (sx, 29.5 + 1.0, 1.0), (sx, -(30.5 + 1.0), 1.0)]
    sim = Go1Sim(obstacles=cylinders)
    lidar = SimLidar(sim.model, spec)
    place(sim)
    ranges = lidar.scan(sim.data)
    a = spec.angles()
    mid, left, right = (int(np.argmin(np.abs(a - v))) for v in (0.0, math.pi / 2, -math.pi / 2))
    assert np.isneginf(ranges[mid])
    assert ranges[left] == pytest.approx(29.5, abs=1e-6)
    assert np.isposinf(ranges[right])
    origin, R = lidar.sensor_pose(sim.data)
    assert_same_ranges(ranges, ray_circles(origin, spec.directions() @ R.T, cylinders, spec))
    assert np.isneginf(ranges).sum() > 10 and np.isposinf(ranges).sum() > 500
    empty = Go1Sim()
    place(empty)
    assert np.isposinf(SimLidar(empty.model, spec).scan(empty.data)).all()     # level beams, no obstacle


# ---- the noise ----------------------------------------------------------------------------------
def test_same_seed_same_scans_and_the_imu_noise_is_untouched():
    sim = Go1Sim(obstacles=CYLINDERS)
    place(sim, 0.0, -1.0, 0.3)
    imu_state = sim.sensors.rng.bit_generator.state

    def scans(seed):
        lidar = SimLidar(sim.model, LidarSpec(), seed=seed)
        return [lidar.scan(sim.data).copy() for _ in range(5)]

    first, again, other = scans(3), scans(3), scans(4)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], other[0])
    assert not np.array_equal(first[0], first[1])          # fresh noise every scan
    assert sim.sensors.rng.bit_generator.state == imu_state


def test_noise_standard_deviation_is_the_specs_at_2_m_and_at_15_m():
    spec = LidarSpec()
    sx = spec.mount_xyz[0]
    near, far = (sx + 2.0 + 1.0, 0.0, 1.0), (sx, 15.0 + 1.0, 1.0)     # nearest points 2 m ahead, 15 m left
    sim = Go1Sim(obstacles=[near, far])
    place(sim)
    lidar = SimLidar(sim.model, spec, seed=11)
    truth, geoms = (v.copy() for v in lidar.true_ranges(sim.data))
    errors = np.array([lidar.scan(sim.data) - truth for _ in range(400)])
    for k, sigma, (lo, hi) in ((0, 0.01, (2.0, 10.0)), (1, 0.03, (15.0, 17.0))):
        beams = (geoms == sim.ix.obstacle_geoms[k]) & (truth >= lo) & (truth <= hi)
        assert beams.sum() >= 20
        e = errors[:, beams].ravel()
        assert np.std(e) == pytest.approx(sigma, rel=0.10), (sigma, np.std(e), e.size)
        assert abs(np.mean(e)) < 0.1 * sigma
        np.testing.assert_allclose(spec.noise_sigma(truth[beams]), sigma)


def test_geom_groups_change_no_physics():
    """The robot's geoms moved to a geom group of their own (for the lidar): the same stand as
    with every geom in group 0, to the last bit."""
    final = []
    for regroup in (False, True):
        sim = Go1Sim()
        if regroup:
            sim.model.geom_group[:] = 0
        _, stand = robot.nominal_stand()
        for _ in range(100):
            sim.set_command(JointCommand(stand, np.zeros(12), robot.static_stand_torques(), sim.time))
            sim.step_control()
        final.append(np.concatenate([sim.data.qpos, sim.data.qvel]))
    np.testing.assert_array_equal(final[0], final[1])


# ---- the bridge ---------------------------------------------------------------------------------
def expected_stamps(t_end: float, rate: float = 40.0, control_dt: float = 0.002) -> list[float]:
    """The first control tick at or after each k / rate, up to t_end."""
    ticks = sorted({math.ceil(k / rate / control_dt - 1e-9) for k in range(int(t_end * rate) + 1)})
    return [round(n * control_dt, 9) for n in ticks if n * control_dt <= t_end + 1e-9]


def scan_recorder(executor) -> list:
    scans = []
    node = Node("scan_recorder", context=executor.context)
    node.create_subscription(LaserScan, topics.SCAN, scans.append, RELIABLE)
    executor.add_node(node)
    return scans


def check_scan_fields(msg: LaserScan, spec: LidarSpec) -> None:
    assert msg.header.frame_id == LIDAR_FRAME == "lidar"
    assert msg.angle_min == pytest.approx(-math.radians(135.0)) and msg.angle_max == pytest.approx(math.radians(135.0))
    assert msg.angle_increment == pytest.approx(math.radians(0.25))
    assert msg.time_increment == 0.0 and msg.scan_time == pytest.approx(0.025)
    assert msg.range_min == pytest.approx(0.1) and msg.range_max == pytest.approx(30.0)
    assert len(msg.ranges) == spec.beams == 1081 and len(msg.intensities) == 0


def test_the_bridge_publishes_scans_at_40_hz_of_sim_time_for_an_external_controller(executor):
    scans = scan_recorder(executor)
    bridge = MujocoBridgeNode(context=executor.context, parameter_overrides=[
        Parameter("lidar", value=True), Parameter("scenario", value="paper_two_obstacles"),
        Parameter("state_source", value="ground_truth")])
    executor.add_node(bridge)
    executor.add_node(StandCommander(executor.context))
    assert bridge.pub_scan.topic_name == "/scan"
    spin_until(executor, lambda: bridge.sim.time >= 0.5 - 1e-9, timeout=60)
    spin_until(executor, lambda: len(scans) >= 21, timeout=10)
    stamps = [ros_codec.from_time(m.header.stamp) for m in scans]
    assert stamps[:21] == pytest.approx(expected_stamps(0.5), abs=1e-9)
    assert expected_stamps(0.1) == pytest.approx([0.0, 0.026, 0.05, 0.076, 0.1])     # 13, 12, 13, 12 ticks
    for msg in scans:
        check_scan_fields(msg, bridge.lidar_spec)
    # ahead: the first obstacle, (3.0, 0.1) radius 0.5, seen from the sensor 0.2 m ahead of the base
    mid = bridge.lidar_spec.beams // 2
    assert scans[-1].ranges[mid] == pytest.approx(3.0 - math.sqrt(0.5 ** 2 - 0.1 ** 2) - 0.2, abs=0.05)
    values = bridge.status_values()
    assert values["lidar_scans"] == bridge.scans_published >= 21
    assert float(values["lidar_scan_ms_median"]) > 0.0
    assert float(values["lidar_last_scan_time"]) == pytest.approx(bridge.lidar.last_time, abs=1e-4)
    assert bridge.lidar.last_time >= 0.5 - 1e-9


def test_the_control_loop_in_process_publishes_the_scans_of_the_same_ticks(executor):
    scans = scan_recorder(executor)
    bridge = MujocoBridgeNode(controller=StandController(), context=executor.context, parameter_overrides=[
        Parameter("lidar", value=True), Parameter("state_source", value="ground_truth")])
    executor.add_node(bridge)
    while bridge.sim.time < 0.3 - 1e-9:
        if not bridge.step_lockstep():
            executor.spin_once(timeout_sec=0.01)
        spin_until_idle(executor)
    stamps = [ros_codec.from_time(m.header.stamp) for m in scans]
    assert stamps == pytest.approx(expected_stamps(0.3), abs=1e-9)     # publish_rate (100 Hz) does not matter
    for msg in scans:
        check_scan_fields(msg, bridge.lidar_spec)
        assert np.isposinf(np.asarray(msg.ranges)).all()             # an empty floor, level beams


def _stand(executor, seconds: float, **overrides):
    """A lockstep stand through ROS: the bridge, and {stamp: (joint positions and velocities, IMU
    readings)} of the ticks up to ``seconds`` as published, and the scans."""
    scans = scan_recorder(executor)
    rec = Node("state_recorder", context=executor.context)
    msgs = {"joints": [], "imu": []}
    rec.create_subscription(JointState, topics.JOINT_STATES, msgs["joints"].append, RELIABLE)
    rec.create_subscription(Imu, topics.IMU, msgs["imu"].append, RELIABLE)
    executor.add_node(rec)
    bridge = MujocoBridgeNode(context=executor.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {"state_source": "ground_truth", **overrides}.items()])
    executor.add_node(bridge)
    executor.add_node(StandCommander(executor.context))
    spin_until(executor, lambda: bridge.sim.time >= seconds + 0.02, timeout=60)
    ticks = {}
    for js, imu in zip(msgs["joints"], msgs["imu"]):
        t = ros_codec.from_time(js.header.stamp)
        assert ros_codec.from_time(imu.header.stamp) == t
        if t <= seconds + 1e-9:
            w, a = imu.angular_velocity, imu.linear_acceleration
            ticks[round(t, 6)] = (*js.position, *js.velocity, w.x, w.y, w.z, a.x, a.y, a.z)
    out = bridge, ticks, [m for m in scans if ros_codec.from_time(m.header.stamp) <= seconds + 1e-9]
    for node in list(executor.get_nodes()):
        executor.remove_node(node)
        node.destroy_node()
    return out


def test_without_lidar_nothing_on_scan_and_with_it_nothing_else_changes(executor):
    off, off_ticks, off_scans = _stand(executor, 0.3)
    on, on_ticks, on_scans = _stand(executor, 0.3, lidar=True, lidar_seed=5)
    assert off.lidar is None and off.pub_scan is None and off_scans == []
    assert not any(k.startswith("lidar") for k in off.status_values())
    assert [ros_codec.from_time(m.header.stamp) for m in on_scans] == pytest.approx(expected_stamps(0.3), abs=1e-9)
    assert len(off_ticks) == len(on_ticks) >= 0.3 / 0.002        # every tick from t = 0
    assert on_ticks == off_ticks     # the joints and the IMU (its noise sequence), to the last bit


@pytest.mark.parametrize("name, value", [("lidar_rate", 0.0), ("lidar_beams", 1), ("lidar_fov_deg", 400.0),
                                         ("lidar_range_max", 0.1), ("lidar_noise_near", -0.01),
                                         ("lidar_mount_xyz", [0.0, 0.0]), ("lidar_mount_rpy", [0.0, 7.0, 0.0])])
def test_bad_lidar_parameters_are_refused_naming_the_parameter(executor, name, value):
    with pytest.raises(Exception, match=name) as info:
        MujocoBridgeNode(context=executor.context, parameter_overrides=[
            Parameter("lidar", value=True), Parameter(name, value=value)])
    if name in ("lidar_range_max", "lidar_mount_xyz", "lidar_mount_rpy"):     # ours (the others: rclpy's ranges)
        assert isinstance(info.value, params.ParameterError)


# ---- base -> lidar ------------------------------------------------------------------------------
def test_tf_static_carries_base_to_lidar_only_with_a_lidar():
    spec = LidarSpec(mount_xyz=[0.15, 0.02, 0.12], mount_rpy=[0.05, -0.1, 0.3])
    plain = {t.child: t for _, t in tf.decode_tf(tf.TransformSource().static_message())}
    with_lidar = {t.child: t for _, t in tf.decode_tf(tf.TransformSource(lidar=spec).static_message())}
    assert LIDAR_FRAME not in plain and set(with_lidar) - set(plain) == {LIDAR_FRAME}
    mount = with_lidar[LIDAR_FRAME]
    assert mount.parent == topics.BASE_FRAME == "base"
    # odom -> base (an /odom) then base -> lidar: where LidarSpec and the simulated lidar put the sensor
    base_pos, base_quat = np.array([1.0, -2.0, 0.3]), np.array([0.02, -0.03, 0.4, 0.9])
    base_quat /= np.linalg.norm(base_quat)
    source = tf.TransformSource(rate=0.0, lidar=spec)
    _, raw = source.on_message(topics.ODOM, serialize_message(
        ros_codec.odometry(1.0, base_pos, base_quat, np.zeros(3), np.zeros(3))))
    tree = {t.child: t for _, t in tf.decode_tf(raw)} | with_lidar
    pose = tf_tree.lookup(tree, LIDAR_FRAME, topics.ODOM_FRAME)
    origin, R = spec.sensor_pose(base_pos, base_quat)
    np.testing.assert_allclose(pose.translation, origin, atol=1e-9)
    np.testing.assert_allclose(pose.rotation, R, atol=1e-9)
    sim = Go1Sim()
    sim.data.qpos[sim.ix.root_qpos:sim.ix.root_qpos + 7] = [*base_pos, base_quat[3], *base_quat[:3]]
    sim_origin, sim_R = SimLidar(sim.model, spec).sensor_pose(sim.data)
    np.testing.assert_allclose(sim_origin, origin, atol=1e-12)
    np.testing.assert_allclose(sim_R, R, atol=1e-12)
