"""The obstacle mapper core against geometry (test/scan_truth.py: scans made by ray-circle
intersection, with the datasheet's noise): the circle fit, the segmentation, mapping errors by
range and radius, the never-smaller rule, no phantoms, two posts closer than the beam spacing,
refinement, merging, see-through removal, the seen grid, and refused input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.common.seen_map import FREE, OCCUPIED, UNSEEN, SeenMap
from obstacle_mapper import kernels as K
from obstacle_mapper.mapper import MapperSettings, ObstacleMapper, PoseEstimate, PoseHistory, Scan
from scan_truth import pose_at, scan_at

SPEC = LidarSpec()
BASE = np.array([0.0, 0.0, 0.3])


def _sensor(base, yaw):
    return np.asarray(base, float)[:2] + SPEC.mount_xyz[0] * np.array([math.cos(yaw), math.sin(yaw)])


def _map(cylinders, poses, rng, mapper=None, std=0.0, **kw):
    """Feed one scan per (base, yaw) to a mapper; returns it."""
    m = mapper or ObstacleMapper(**kw)
    for k, (base, yaw) in enumerate(poses):
        m.update(scan_at(SPEC, base, yaw, cylinders, rng, stamp=0.025 * k),
                 pose_at(base, yaw, 0.025 * k, std=std))
    return m


def _contains(o, cx, cy, r) -> bool:
    """The mapped (published) disc contains the true one."""
    return math.hypot(o.cx - cx, o.cy - cy) + r <= o.radius + 1e-12


# ---------------------------------------------------------------------------- the fit
def test_the_circle_fit_recovers_a_circle_and_states_its_uncertainty():
    rng = np.random.default_rng(3)
    for arc_deg, sigma in ((360, 0.0), (180, 0.01), (90, 0.01)):
        a = np.linspace(0.0, math.radians(arc_deg), 60, endpoint=arc_deg < 360)
        x = 1.5 + 0.4 * np.cos(a) + rng.normal(0, sigma, a.size) if sigma else 1.5 + 0.4 * np.cos(a)
        y = -2.0 + 0.4 * np.sin(a) + (rng.normal(0, sigma, a.size) if sigma else 0.0)
        f = K.fit_circle(np.ascontiguousarray(x), np.ascontiguousarray(y), 1e-3)
        assert f[K.OK] == 1.0
        tol = 1e-9 if sigma == 0 else 5 * math.sqrt(max(f[K.C_XX], f[K.C_YY], f[K.C_RR]))
        assert abs(f[K.CX] - 1.5) <= tol and abs(f[K.CY] + 2.0) <= tol and abs(f[K.R] - 0.4) <= tol
    # the geometric fit minimises the orthogonal distances: no small step lowers them
    a = np.linspace(0.0, 2.0, 40)
    x, y = 0.3 * np.cos(a) + rng.normal(0, 0.01, 40), 0.3 * np.sin(a) + rng.normal(0, 0.01, 40)
    f = K.fit_circle(x, y, 0.01)

    def sse(c):
        return float(np.sum((np.hypot(x - c[0], y - c[1]) - c[2]) ** 2))

    best = sse(f[:3])
    for d in np.eye(3) * 1e-4:
        assert sse(f[:3] + d) >= best and sse(f[:3] - d) >= best
    # a short arc leaves the circle poorly constrained, and the covariance says so
    a = np.linspace(0.0, math.radians(20), 15)
    short = K.fit_circle(0.5 * np.cos(a) + rng.normal(0, 0.01, 15), 0.5 * np.sin(a) + rng.normal(0, 0.01, 15), 0.01)
    assert short[K.OK] == 0.0 or math.sqrt(short[K.C_RR]) > 0.1


def test_segments_break_at_gaps_and_missing_beams():
    r = np.array([2.0, 2.0, 2.0, 5.0, 5.0, 0.0, 3.0, 3.0])
    valid = r > 0
    ang = np.arange(8) * 0.01
    x, y = r * np.cos(ang), r * np.sin(ang)
    segs = K.segments(x, y, r, valid, 0.03, 0.01, 0.05)
    assert segs.tolist() == [[0, 3], [3, 5], [6, 8]]


# ---------------------------------------------------------------------------- mapping errors
@pytest.mark.parametrize("distance", [1.0, 3.0, 5.0])
def test_mapping_errors_by_range_and_radius_and_never_smaller(distance):
    """Cylinders of 0.1-0.7 m at 1, 3 and 5 m from the sensor, 10 placements each, 5 scans with
    the datasheet's noise: the centre within 2 cm, the radius within 1.5 cm, and every published
    disc contains the true cylinder."""
    rng = np.random.default_rng(int(distance * 10))
    for radius in (0.1, 0.3, 0.5, 0.7):
        for _ in range(10):
            yaw = rng.uniform(-math.pi, math.pi)
            bearing = yaw + rng.uniform(-1.0, 1.0)
            c = _sensor(BASE, yaw) + (distance + radius) * np.array([math.cos(bearing), math.sin(bearing)])
            m = _map([(c[0], c[1], radius)], [(BASE, yaw)] * 5, rng)
            (o,) = m.obstacles()
            assert math.hypot(o.cx - c[0], o.cy - c[1]) < 0.02, (distance, radius, o)
            assert abs(o.radius_fit - radius) < 0.015, (distance, radius, o)
            assert _contains(o, c[0], c[1], radius), (distance, radius, o)


def test_returns_beyond_map_range_are_not_mapped():
    rng = np.random.default_rng(9)
    m = _map([(10.5, 0.0, 0.3)], [(BASE, 0.0)] * 5, rng)          # its surface 10 m away
    assert m.obstacles(include_tentative=True) == []
    m = _map([(10.5, 0.0, 0.3)], [(BASE, 0.0)] * 5, rng, settings=MapperSettings(map_range=12.0))
    assert len(m.obstacles()) == 1


def test_a_partly_seen_cylinder_is_inflated_by_its_uncertainty_and_the_pose_covariance():
    """Seen from one side once, then all round: the published disc always holds the truth, and it
    shrinks towards the fit as more is seen; the estimator's position std adds 3 sigma."""
    rng = np.random.default_rng(7)
    cyl = (4.0, 0.0, 0.6)
    m = _map([cyl], [(BASE, 0.0)] * 2, rng)
    (first,) = m.obstacles()
    assert _contains(first, *cyl)
    ring = [(np.array([4.0 - 2.5 * math.cos(a), -2.5 * math.sin(a), 0.3]), -a) for a in np.linspace(0, 2 * math.pi, 24)]
    _map([cyl], ring, rng, mapper=m)
    (full,) = m.obstacles()
    assert _contains(full, *cyl) and full.std_center <= first.std_center and full.points > first.points
    loose = _map([cyl], [(BASE, 0.0)] * 2, np.random.default_rng(7), std=0.05)
    (o,) = loose.obstacles()
    assert o.radius - first.radius == pytest.approx(3 * 0.05, abs=0.01)


@pytest.mark.parametrize("post_y", [0.7, 0.75, 0.8, 0.9])
def test_a_sliver_of_a_post_behind_another_is_never_a_disc_of_metres(post_y):
    """A 0.3 m post at 5 m whose edge shows past a 0.5 m cylinder at 3 m (a few beams of it): it is
    published only once its circle is known (or after confirm_anyway_scans), never with a disc
    that could swallow the robot, and always holding the post."""
    rng = np.random.default_rng(0)
    world = [(3.0, 0.0, 0.5), (5.0, post_y, 0.3)]
    m = ObstacleMapper()
    for k in range(15):
        m.update(scan_at(SPEC, BASE, 0.0, world, rng, stamp=0.025 * k), pose_at(BASE, 0.0, 0.025 * k))
        for o in m.obstacles():
            assert o.radius < 1.0, (k, o)
            near = min(world, key=lambda c: math.hypot(o.cx - c[0], o.cy - c[1]))
            assert _contains(o, *near), (k, o)
    assert len(m.obstacles()) == 2


def test_no_phantom_obstacle_in_10000_scans_of_an_empty_world():
    """A floor only, the base rolling and pitching up to 4 deg and bobbing 5 cm: the floor returns
    of a tilted scan plane are not obstacles, noise never confirms one."""
    rng = np.random.default_rng(11)
    m = ObstacleMapper()
    for k in range(10_000):
        rpy = (rng.uniform(-0.07, 0.07), rng.uniform(-0.07, 0.07), rng.uniform(-math.pi, math.pi))
        base = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.3 + rng.uniform(-0.05, 0.05)])
        m.update(scan_at(SPEC, base, rpy[2], [], rng, stamp=0.025 * k, rpy=rpy),
                 pose_at(base, rpy[2], 0.025 * k, rpy=rpy))
    assert m.obstacles(include_tentative=True) == []
    assert m.counters["mapped"] == 0


def test_two_posts_closer_than_the_beam_spacing():
    """Two 0.2 m posts 1 cm apart at 5 m (the beams are 2.2 cm apart there): one segment, split into
    two circles, or one disc; either way every post lies inside a published disc."""
    rng = np.random.default_rng(5)
    posts = [(5.2, -0.205, 0.2), (5.2, 0.205, 0.2)]
    m = _map(posts, [(BASE, 0.0)] * 6, rng)
    obs = m.obstacles()
    assert 1 <= len(obs) <= 2
    for p in posts:
        assert any(_contains(o, *p) for o in obs), (p, obs)


def test_a_duplicate_is_merged_and_an_obstacle_seen_through_is_removed():
    rng = np.random.default_rng(2)
    cyl = (3.0, 0.0, 0.4)
    m = _map([cyl], [(BASE, 0.0)] * 3, rng)
    # a second track of the same cylinder (as two partial views can start): merged on the next scan
    t = m.tracks[0]
    m._segment(t.points()[:20, 0] + 0.01, t.points()[:20, 1], 2.6, 0.01, 1.0, set(), set(), depth=0)
    m.update(scan_at(SPEC, BASE, 0.0, [cyl], rng, stamp=1.0), pose_at(BASE, 0.0, 1.0))
    assert len(m.obstacles(include_tentative=True)) == 1
    # the cylinder is gone (a door that opened): beams pass through where it was
    for k in range(m.settings.see_through_scans):
        events = m.update(scan_at(SPEC, BASE, 0.0, [], rng, stamp=2.0 + 0.025 * k), pose_at(BASE, 0.0, 2.0))
    assert m.obstacles() == [] and m.counters["removed"] == 1 and "seen through" in events[-1]


def test_the_seen_grid_marks_what_the_beams_crossed():
    rng = np.random.default_rng(1)
    m = _map([(3.0, 0.0, 0.5)], [(BASE, 0.0)] * 3, rng)     # confirmed after two scans
    g = m.seen

    def cell(x, y):
        return int(g.cells[int((y - g.origin_y) // g.resolution), int((x - g.origin_x) // g.resolution)])

    assert cell(1.5, 0.0) == FREE          # in front of the cylinder
    assert cell(3.0, 0.0) == OCCUPIED      # the cylinder (its returns, then its published disc)
    assert cell(4.5, 0.0) == UNSEEN        # its shadow
    assert cell(-2.0, 0.0) == UNSEEN       # behind the robot: outside the 270 deg
    assert cell(0.0, 5.0) == FREE          # to the side, nothing there
    assert cell(0.0, 9.0) == UNSEEN        # beyond seen_range


def _python_sight_limit(seen, pts, radius, foot):
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    ny, nx = seen.cells.shape
    for k, p in enumerate(pts):
        for i in range(ny):
            for j in range(nx):
                c = np.array([seen.origin_x + (j + 0.5) * seen.resolution, seen.origin_y + (i + 0.5) * seen.resolution])
                half = 0.5 * seen.resolution

                def touches(q):      # the disc of radius round q touches the cell
                    return np.linalg.norm(np.clip(q, c - half, c + half) - q) <= radius

                if touches(p) and not touches(foot) and not touches(pts[0]) and seen.cells[i, j] == UNSEEN:
                    return s[k - 1] if k else 0.0
    return s[-1]


def test_the_sight_limit_against_a_plain_python_one():
    rng = np.random.default_rng(4)
    for _ in range(20):
        seen = SeenMap.empty(0.0, 0.0, 4.0, 0.2)
        seen.cells[:] = np.where(rng.random(seen.cells.shape) < 0.9, FREE, UNSEEN).astype(np.int8)
        pts = np.cumsum(rng.normal(0, 0.1, (30, 2)), axis=0)
        foot = pts[0] + rng.normal(0, 0.05, 2)
        assert seen.sight_limit(pts, 0.3, foot) == pytest.approx(_python_sight_limit(seen, pts, 0.3, foot))
    off = SeenMap.empty(0.0, 0.0, 1.0, 0.1)
    off.cells[:] = FREE
    assert off.sight_limit(np.array([[0.0, 0.0], [0.2, 0.0], [2.0, 0.0]]), 0.2) == pytest.approx(0.2)  # off the grid


# ---------------------------------------------------------------------------- refused input
def _scan(**change):
    base = scan_at(SPEC, BASE, 0.0, [(3.0, 0.0, 0.5)])
    values = {**base.__dict__, **change}
    return Scan(**values)


@pytest.mark.parametrize("change, words", [
    ({"ranges": np.full(1081, np.nan)}, "ranges[0] must not be NaN"),
    ({"ranges": np.full(1081, -1.0)}, "ranges[0] must be >= 0"),
    ({"ranges": np.full(100, 2.0)}, "must have 1081 values"),
    ({"angle_increment": -SPEC.angle_increment}, "angles must increase"),
    ({"angle_min": SPEC.angle_max, "angle_max": SPEC.angle_min}, "angles must increase"),
    ({"angle_increment": 2 * SPEC.angle_increment}, "angle_increment must be"),
    ({"frame_id": "base"}, "frame_id must be 'lidar'"),
    ({"stamp": math.inf}, "stamp must be finite"),
])
def test_a_bad_scan_is_refused_naming_the_field_and_the_map_is_kept(change, words):
    rng = np.random.default_rng(0)
    m = _map([(3.0, 0.0, 0.5)], [(BASE, 0.0)] * 3, rng)
    before = m.rows()
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        m.update(_scan(**change), pose_at(BASE, 0.0))
    assert m.rows() == before


def test_infinities_are_legal_returns():
    r = np.full(1081, np.inf)
    r[:10] = -np.inf                   # REP 117: closer than range_min
    m = ObstacleMapper()
    m.update(_scan(ranges=r), pose_at(BASE, 0.0))
    assert m.obstacles(include_tentative=True) == [] and m.counters["scans"] == 1


def test_a_bad_pose_is_refused():
    m = ObstacleMapper()
    for pose, words in ((PoseEstimate(0.0, np.array([np.nan, 0, 0.3]), np.array([0, 0, 0, 1.0]), np.eye(2)), "position"),
                        (PoseEstimate(0.0, BASE, np.array([0, 0, 0, 2.0]), np.eye(2)), "unit quaternion"),
                        (PoseEstimate(0.0, BASE, np.array([0, 0, 0, 1.0]), -np.eye(2)), "semi-definite")):
        with pytest.raises(ValueError, match=words):
            m.update(_scan(), pose)
    assert m.counters["scans"] == 0


def test_settings_are_checked():
    with pytest.raises(ValueError, match="radius_max must be > radius_min"):
        MapperSettings(radius_min=1.0, radius_max=0.5)
    with pytest.raises(ValueError, match="min_points must be an integer >= 3"):
        MapperSettings(min_points=2)


def test_the_pose_history_interpolates_and_refuses_gaps():
    h = PoseHistory(span=1.0)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    h.add(PoseEstimate(0.00, np.array([0.0, 0.0, 0.3]), q, np.eye(2) * 1e-4))
    h.add(PoseEstimate(0.01, np.array([0.01, 0.0, 0.3]), q, np.eye(2) * 2e-4))
    p = h.at(0.005, 0.02)
    assert p.position[0] == pytest.approx(0.005) and p.position_cov[0, 0] == pytest.approx(2e-4)
    assert h.at(0.5, 0.02) is None
    h.add(PoseEstimate(0.005, np.array([9.0, 0.0, 0.3]), q, np.eye(2)))   # out of order: ignored
    assert h.at(0.005, 0.02).position[0] == pytest.approx(0.005)
