"""The obstacle mapper core (no rclpy): scans of the trunk lidar and the estimated pose in,
circular obstacles out (the rows the density planner takes: cx, cy, r, s), and the grid of what
has been seen (for the body planner's sight limit).

Per scan (:meth:`ObstacleMapper.update`):

1. **Returns in the world.** Each beam's return is put in the world with the estimated base
   pose at the scan's stamp and the sensor's mount (``common.lidar``), in 3-D: a return below
   ``ground_height`` is the floor (a tilted scan plane reaches it), above ``max_height`` not an
   obstacle of the plane, within ``self_radius`` of the base the robot itself, beyond
   ``map_range`` too far to map (a 0.2 m post at 10 m is 4-5 beams with 3 cm of noise: its fits
   were off by up to 7 cm and 2 in 10 of its published discs did not hold it; the robot maps it
   seconds later from closer); none of them is an obstacle point.
2. **What has been seen.** Every beam marks the cells it crossed as seen, up to its return, the
   floor it reached, or ``seen_range`` for a beam without a return; the cell of an obstacle
   return is marked occupied, as are the confirmed obstacles' discs and the robot's footprint.
3. **Segments.** Consecutive obstacle points closer than the adaptive breakpoint distance
   (Borges and Aldon: the gap a surface at ``breakpoint_angle_deg`` to the beam would leave,
   plus the noise) form a segment (``kernels.segments``).
4. **Circles.** Each segment of at least ``min_points`` points that belongs to no mapped
   obstacle is fitted with a circle (geometric least squares, ``kernels.fit_circle``, with its
   covariance). A segment whose fit leaves more than ``fit_tolerance`` times the noise of
   residual is split where two circles fit it best (two posts closer than the beam spacing make
   one segment) and each part is tried again, twice at most. Fits with a radius outside
   [``radius_min``, ``radius_max``] or an uncertainty above ``max_fit_std`` are refused (a wall,
   a corner, noise) and counted by reason.
5. **Association and refinement.** A segment belongs to the mapped obstacle whose circle its
   points lie on (median distance to the circle within ``gate``). Its points join that
   obstacle's points (at most ``points_per_bin`` per 5 deg of bearing round the centre, newest
   kept: an arc seen a hundred times does not outweigh one seen once) and the obstacle is
   fitted again on all of them: the more of the cylinder is seen, the better its centre and
   radius. A new fit starts a tentative obstacle; it is confirmed (published) once it has been
   seen in ``confirm_scans`` scans with its centre and radius known to ``confirm_std`` (or in
   ``confirm_anyway_scans`` scans, however well: then inflated by what it is), and a tentative
   one not seen again for ``tentative_scans`` scans is dropped (a phantom). A first glimpse of
   a post behind another, a few points of its edge, would be published with a disc of metres
   (its fit's sigmas) that could swallow the robot; a few scans later it is known to
   centimetres.
6. **Duplicates.** Two obstacles whose fitted circles overlap are fitted as one; if that circle
   fits their points as well as each did (``fit_tolerance``), they are merged.
7. **Seen through.** A mapped obstacle through whose inner half ``see_through_beams`` beams
   pass (their return or ``range_max`` beyond it) while none of its points is seen, in
   ``see_through_scans`` scans in a row, is removed (the world is static, so nothing is
   forgotten otherwise).

**Never mapped smaller than it is.** The published radius is the fitted one plus
``inflation_sigmas`` times (the radius's and the centre's standard deviations from the fit,
which are large while little of the cylinder has been seen, plus the estimator's position
standard deviation at the scan) plus the lidar's systematic accuracy. The sensing radius is
the published radius plus ``sensing_width``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from legged_density_planner.common.lidar import LidarSpec, finite_pose
from legged_density_planner.common.seen_map import FREE, OCCUPIED, SeenMap
from legged_density_planner.common.validation import (check_positive_fields, finite_number, integer_at_least,
                                                      nonnegative_number, positive_number)
from obstacle_mapper import kernels as K

N_BINS = 72          # bearing bins round an obstacle's centre (5 deg)


@dataclass(frozen=True)
class MapperSettings:
    ground_height: float = 0.08        # m, returns below this height are the floor
    max_height: float = 2.0            # m, returns above this height are not of the scan plane
    self_radius: float = 0.3           # m, returns this near the base are the robot
    map_range: float = 8.0             # m, farther returns are not mapped (too few, too noisy beams on a post)
    breakpoint_angle_deg: float = 10.0  # Borges-Aldon lambda
    min_gap: float = 0.05              # m, the least breakpoint distance
    min_points: int = 5                # points of a segment that can start an obstacle
    fit_tolerance: float = 3.0         # a fit's RMS residual may be this many noise sigmas
    radius_min: float = 0.03           # m
    radius_max: float = 1.5            # m
    max_fit_std: float = 0.25          # m, the largest centre/radius std of a fit that starts an obstacle
    gate: float = 0.15                 # m, median distance of a segment to a mapped circle to belong to it
    points_per_bin: int = 12           # points kept per 5 deg bin of an obstacle
    confirm_scans: int = 2             # scans an obstacle must be seen in before it is published
    confirm_std: float = 0.1           # m, and its centre std + radius std at most this (a well-seen arc) ...
    confirm_anyway_scans: int = 10     # ... or seen in this many scans (then inflated by what it is)
    tentative_scans: int = 20          # scans a tentative obstacle may go unseen before it is dropped
    see_through_beams: int = 3         # beams through an obstacle's inner half that count as a strike
    see_through_scans: int = 5         # strikes in a row that remove it
    inflation_sigmas: float = 3.0      # published radius: fit + this many sigmas (fit and pose) + accuracy
    sensing_width: float = 0.5         # m, sensing radius - published radius
    seen_range: float = 8.0            # m, a beam without a return marks this far as seen
    seen_resolution: float = 0.1       # m per cell of the seen grid
    seen_size: float = 30.0            # m, side of the seen grid (centred on the first pose)
    footprint_radius: float = 0.35     # m, the robot's own disc, marked seen

    def __post_init__(self):
        check_positive_fields(self, ("max_height", "map_range", "breakpoint_angle_deg", "min_gap", "fit_tolerance",
                                     "radius_min", "confirm_std", "radius_max", "max_fit_std", "gate", "inflation_sigmas", "sensing_width",
                                     "seen_range", "seen_resolution", "seen_size"))
        for name in ("ground_height", "self_radius", "footprint_radius"):
            nonnegative_number(name, getattr(self, name))
        for name, low in (("min_points", 3), ("points_per_bin", 1), ("confirm_scans", 1), ("confirm_anyway_scans", 1),
                          ("tentative_scans", 1),
                          ("see_through_beams", 1), ("see_through_scans", 1)):
            integer_at_least(name, getattr(self, name), low)
        if not self.radius_max > self.radius_min:
            raise ValueError(f"radius_max must be > radius_min ({self.radius_min}), got {self.radius_max!r}")
        if not self.max_height > self.ground_height:
            raise ValueError(f"max_height must be > ground_height ({self.ground_height}), got {self.max_height!r}")
        if not 0.0 < self.breakpoint_angle_deg < 90.0:
            raise ValueError(f"breakpoint_angle_deg must be in (0, 90), got {self.breakpoint_angle_deg!r}")

    @staticmethod
    def names() -> tuple[str, ...]:
        return tuple(f.name for f in fields(MapperSettings))


@dataclass(frozen=True)
class Scan:
    """A LaserScan's content: stamp (s), frame, the beam geometry and the ranges (+inf: no
    return, -inf: closer than range_min, REP 117)."""

    stamp: float
    frame_id: str
    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    time_increment: float = 0.0
    scan_time: float = 0.0


@dataclass(frozen=True)
class PoseEstimate:
    """The estimated base pose at a stamp, with the covariance of its planar position."""

    stamp: float
    position: np.ndarray          # (3,) m, odom frame
    orientation: np.ndarray       # (4,) x, y, z, w
    position_cov: np.ndarray      # (2, 2) m^2, x-y block of the estimate's covariance


@dataclass(frozen=True)
class MappedObstacle:
    """A mapped obstacle as published: the fit and what it is inflated to."""

    id: int
    cx: float
    cy: float
    radius_fit: float
    radius: float                 # published (inflated) radius
    sensing_radius: float
    std_center: float             # m, the larger std of the centre
    std_radius: float             # m
    points: int
    scans: int                    # scans it was seen in
    confirmed: bool
    first_seen: float             # s, stamp of the scan that started it
    first_range: float            # m, distance from the sensor to its surface then

    def row(self) -> tuple[float, float, float, float]:
        return (self.cx, self.cy, self.radius, self.sensing_radius)


class _Track:
    """A mapped obstacle's working state: its points by bearing bin round its centre and its fit."""

    def __init__(self, ident: int, fit: np.ndarray, x: np.ndarray, y: np.ndarray, stamp: float, first_range: float,
                 per_bin: int):
        self.id = ident
        self.store = np.zeros((N_BINS, per_bin, 2))
        self.fill = np.zeros(N_BINS, np.int64)
        self.head = np.zeros(N_BINS, np.int64)
        self._slots = np.arange(per_bin)
        self.fit = fit
        self.scans = 0
        self.unseen = 0
        self.strikes = 0
        self.confirmed = False
        self.first_seen = stamp
        self.first_range = first_range
        self.add(x, y)

    def add(self, x: np.ndarray, y: np.ndarray) -> None:
        K.add_points(self.store, self.fill, self.head, float(self.fit[K.CX]), float(self.fit[K.CY]),
                     np.ascontiguousarray(x, float), np.ascontiguousarray(y, float))

    def clear(self) -> None:
        self.fill[:] = 0
        self.head[:] = 0

    def points(self) -> np.ndarray:
        return self.store[self._slots[None, :] < self.fill[:, None]]

    def count(self) -> int:
        return int(self.fill.sum())

    def refit(self, sigma: float) -> bool:
        pts = self.points()
        fit = K.fit_circle(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), sigma)
        if fit[K.OK] > 0.0:
            self.fit = fit
            return True
        return False

    def std(self) -> tuple[float, float]:
        """(the centre's larger std: the 2x2 covariance's larger eigenvalue, the radius's std)."""
        f = self.fit
        a, b, c = f[K.C_XX], f[K.C_XY], f[K.C_YY]
        big = 0.5 * (a + c) + math.sqrt(0.25 * (a - c) ** 2 + b * b)
        return math.sqrt(max(big, 0.0)), math.sqrt(max(f[K.C_RR], 0.0))


def _fit_ok(fit: np.ndarray, sigma: float, s: MapperSettings) -> str | None:
    """None if a segment's fit may start an obstacle, else the reason it may not."""
    if fit[K.OK] <= 0.0:
        return "no_circle"
    if fit[K.RMS] > s.fit_tolerance * sigma:
        return "not_a_circle"
    if not s.radius_min <= fit[K.R] <= s.radius_max:
        return "radius_out_of_range"
    std_c = math.sqrt(max(fit[K.C_XX], fit[K.C_YY]))
    if max(std_c, math.sqrt(fit[K.C_RR])) > s.max_fit_std:
        return "poorly_constrained"
    return None


def check_scan(scan: Scan, lidar: LidarSpec, frame_id: str) -> np.ndarray:
    """The ranges of a scan that matches the configured lidar, as float64; ValueError naming the
    field and the value otherwise (NaN, a negative range, sizes, angles, frame)."""
    if scan.frame_id != frame_id:
        raise ValueError(f"scan header.frame_id must be {frame_id!r}, got {scan.frame_id!r}")
    finite_number("scan stamp", scan.stamp)
    for name in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max", "time_increment",
                 "scan_time"):
        finite_number(f"scan {name}", getattr(scan, name))
    for name in ("time_increment", "scan_time"):
        nonnegative_number(f"scan {name}", getattr(scan, name))
    if not scan.angle_increment > 0.0 or not scan.angle_max > scan.angle_min:
        raise ValueError(f"scan angles must increase: angle_min {scan.angle_min!r}, angle_max {scan.angle_max!r}, "
                         f"angle_increment {scan.angle_increment!r}")
    ranges = np.asarray(scan.ranges, dtype=float).ravel()
    if len(ranges) != lidar.beams:
        raise ValueError(f"scan ranges must have {lidar.beams} values (the configured lidar's beams), "
                         f"got {len(ranges)}")
    for name, want, tol in (("angle_min", lidar.angle_min, 1e-5), ("angle_max", lidar.angle_max, 1e-5),
                            ("angle_increment", lidar.angle_increment, 1e-7), ("range_min", lidar.range_min, 1e-5),
                            ("range_max", lidar.range_max, 1e-4)):
        got = getattr(scan, name)
        if abs(got - want) > tol:      # float32 in the message: a few 1e-8 rad, a few 1e-6 m
            raise ValueError(f"scan {name} must be {want:.6f} (the configured lidar), got {got!r}")
    nan = np.isnan(ranges)
    if nan.any():
        raise ValueError(f"scan ranges[{int(np.argmax(nan))}] must not be NaN")
    negative = np.isfinite(ranges) & (ranges < 0.0)
    if negative.any():
        k = int(np.argmax(negative))
        raise ValueError(f"scan ranges[{k}] must be >= 0 (or +-inf), got {ranges[k]!r}")
    return ranges


def check_pose(pose: PoseEstimate) -> tuple[np.ndarray, np.ndarray, float]:
    """(position, unit quaternion, position std: sqrt of the covariance's largest eigenvalue)."""
    p, q = finite_pose("pose", pose.position, pose.orientation)
    cov = np.asarray(pose.position_cov, float)
    if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
        raise ValueError(f"pose position_cov must be a finite 2x2 matrix, got {cov.tolist()}")
    eig = np.linalg.eigvalsh(0.5 * (cov + cov.T))
    if eig[0] < -1e-9:
        raise ValueError(f"pose position_cov must be positive semi-definite, got eigenvalues {eig.tolist()}")
    return p, q, math.sqrt(max(float(eig[-1]), 0.0))


class ObstacleMapper:
    """The mapper's workspace: its tracks, the seen grid, counters. ``update`` per scan."""

    def __init__(self, settings: MapperSettings | None = None, lidar: LidarSpec | None = None,
                 frame_id: str = "lidar"):
        self.lidar = lidar or LidarSpec()
        self.frame_id = frame_id
        self._dirs = self.lidar.directions()
        self.configure(settings or MapperSettings())
        self.tracks: list[_Track] = []
        self.seen: SeenMap | None = None
        self._next_id = 0
        self._pose_std = 0.0
        self.counters = {"scans": 0, "segments": 0, "mapped": 0, "confirmed": 0, "merged": 0, "removed": 0,
                         "dropped_tentative": 0, "splits": 0}
        self.refused = {"too_few_points": 0, "no_circle": 0, "not_a_circle": 0, "radius_out_of_range": 0,
                        "poorly_constrained": 0}
        self.events: list[str] = []         # what the last update changed, for the status and log

    def configure(self, settings: MapperSettings) -> None:
        """New settings (from the next scan on; what is mapped stays)."""
        if not isinstance(settings, MapperSettings):
            raise ValueError(f"settings must be MapperSettings, got {settings!r}")
        lam = math.radians(settings.breakpoint_angle_deg)
        dphi = self.lidar.angle_increment
        if not lam > dphi:
            raise ValueError(f"breakpoint_angle_deg must exceed the beam spacing ({math.degrees(dphi):.3g} deg), "
                             f"got {settings.breakpoint_angle_deg!r}")
        self.settings = settings
        self._ratio = math.sin(dphi) / math.sin(lam - dphi)

    def reset(self) -> None:
        self.__init__(self.settings, self.lidar, self.frame_id)

    # ------------------------------------------------------------------ one scan
    def update(self, scan: Scan, pose: PoseEstimate) -> list[str]:
        """Take one scan at the estimated pose of its stamp; returns what changed (events).
        ValueError (naming the field) leaves the map as it was."""
        ranges = check_scan(scan, self.lidar, self.frame_id)
        pos, quat, pos_std = check_pose(pose)
        s = self.settings
        self.events = []
        self._pose_std = pos_std
        origin, R = self.lidar.sensor_pose(pos, quat)
        world_dirs = self._dirs @ R.T
        returned = np.isfinite(ranges) & (ranges >= self.lidar.range_min) & (ranges <= self.lidar.range_max)
        r = np.where(returned, ranges, 0.0)
        pts = origin + world_dirs * r[:, None]
        z = pts[:, 2]
        floor = returned & (z < s.ground_height)
        mine = np.hypot(pts[:, 0] - pos[0], pts[:, 1] - pos[1]) < s.self_radius
        obstacle = returned & ~floor & (z <= s.max_height) & ~mine & (ranges <= s.map_range)
        self.counters["scans"] += 1
        if self.seen is None:
            self.seen = SeenMap.empty(pos[0], pos[1], s.seen_size, s.seen_resolution)
        self._mark_seen(origin, world_dirs, ranges, returned, obstacle, pos)
        sigma = float(np.median(self.lidar.noise_sigma(ranges[obstacle]))) if obstacle.any() else self.lidar.noise_near
        x = np.ascontiguousarray(pts[:, 0])
        y = np.ascontiguousarray(pts[:, 1])
        rr = np.ascontiguousarray(np.where(obstacle, ranges, 0.0))
        segs = K.segments(x, y, rr, obstacle, self._ratio, sigma, s.min_gap)
        self.counters["segments"] += len(segs)
        seen_now = set()
        touched = set()
        for lo, hi in segs:
            self._segment(x[lo:hi], y[lo:hi], float(np.min(rr[lo:hi])), sigma, scan.stamp, seen_now, touched, depth=0)
        for t in self.tracks:
            if t.id in touched:
                t.refit(sigma)
        self._merge(sigma)
        self._see_through(origin, world_dirs, ranges, returned, seen_now)
        self._age(seen_now)
        self._mark_obstacles()
        return self.events

    def _segment(self, x, y, nearest: float, sigma: float, stamp: float, seen_now: set, touched: set,
                 depth: int) -> None:
        s = self.settings
        track = self._associate(x, y)
        if track is not None:
            track.add(x, y)
            seen_now.add(track.id)
            touched.add(track.id)
            return
        if len(x) < s.min_points:
            self.refused["too_few_points"] += 1
            return
        fit = K.fit_circle(np.ascontiguousarray(x), np.ascontiguousarray(y), sigma)
        reason = _fit_ok(fit, sigma, s)
        if reason == "not_a_circle" and depth < 2 and len(x) >= 2 * s.min_points:
            k, _ = K.best_split(np.ascontiguousarray(x), np.ascontiguousarray(y), s.min_points,
                                max(1, len(x) // 40), sigma)
            if k > 0:
                k = int(k)
                self.counters["splits"] += 1
                self._segment(x[:k], y[:k], nearest, sigma, stamp, seen_now, touched, depth + 1)
                self._segment(x[k:], y[k:], nearest, sigma, stamp, seen_now, touched, depth + 1)
                return
        if reason is not None:
            self.refused[reason] += 1
            return
        t = _Track(self._next_id, fit, x, y, stamp, nearest, s.points_per_bin)
        self._next_id += 1
        self.tracks.append(t)
        seen_now.add(t.id)
        self.counters["mapped"] += 1

    def _associate(self, x, y) -> _Track | None:
        if not self.tracks:
            return None
        circles = np.array([[t.fit[K.CX], t.fit[K.CY], t.fit[K.R]] for t in self.tracks])
        k, d = K.nearest_circle(circles, np.ascontiguousarray(x), np.ascontiguousarray(y))
        return self.tracks[int(k)] if k >= 0 and d < self.settings.gate else None

    def _merge(self, sigma: float) -> None:
        s = self.settings
        merged = True
        while merged:
            merged = False
            for i, a in enumerate(self.tracks):
                for b in self.tracks[i + 1:]:
                    fa, fb = a.fit, b.fit
                    if math.hypot(fa[K.CX] - fb[K.CX], fa[K.CY] - fb[K.CY]) >= fa[K.R] + fb[K.R]:
                        continue
                    pts = np.vstack([a.points(), b.points()])
                    fit = K.fit_circle(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), sigma)
                    if fit[K.OK] <= 0.0 or fit[K.RMS] > s.fit_tolerance * sigma:
                        continue
                    keep, gone = (a, b) if a.id < b.id else (b, a)
                    keep.fit = fit
                    keep.clear()
                    keep.add(pts[:, 0], pts[:, 1])
                    keep.refit(sigma)
                    keep.scans = max(keep.scans, gone.scans)
                    keep.confirmed = keep.confirmed or gone.confirmed
                    keep.first_seen = min(keep.first_seen, gone.first_seen)
                    keep.first_range = max(keep.first_range, gone.first_range)
                    self.tracks.remove(gone)
                    self.counters["merged"] += 1
                    self.events.append(f"merged obstacle {gone.id} into {keep.id}")
                    merged = True
                    break
                if merged:
                    break

    def _see_through(self, origin, dirs, ranges, returned, seen_now: set) -> None:
        s = self.settings
        if not self.tracks:
            return
        u = dirs[:, :2]
        norm = np.linalg.norm(u, axis=1)
        u = u / np.maximum(norm, 1e-12)[:, None]
        reach = np.where(returned, ranges * norm, np.where(ranges == np.inf, self.lidar.range_max * norm, 0.0))
        for t in list(self.tracks):
            if t.id in seen_now:
                t.strikes = 0
                continue
            c = np.array([t.fit[K.CX] - origin[0], t.fit[K.CY] - origin[1]])
            along = u @ c
            across = np.abs(u[:, 0] * c[1] - u[:, 1] * c[0])
            through = (along > 0.0) & (across < 0.5 * t.fit[K.R]) & (reach > along + t.fit[K.R])
            if int(np.count_nonzero(through)) >= s.see_through_beams:
                t.strikes += 1
                if t.strikes >= s.see_through_scans:
                    self.tracks.remove(t)
                    self.counters["removed"] += 1
                    self.events.append(f"removed obstacle {t.id} at ({t.fit[K.CX]:.2f}, {t.fit[K.CY]:.2f}): "
                                       f"seen through in {t.strikes} scans")

    def _age(self, seen_now: set) -> None:
        s = self.settings
        for t in list(self.tracks):
            if t.id in seen_now:
                t.scans += 1
                t.unseen = 0
                if not t.confirmed and t.scans >= s.confirm_scans and (
                        sum(t.std()) <= s.confirm_std or t.scans >= max(s.confirm_anyway_scans, s.confirm_scans)):
                    t.confirmed = True
                    self.counters["confirmed"] += 1
                    o = self._published(t)
                    self.events.append(f"mapped obstacle {t.id} at ({o.cx:.2f}, {o.cy:.2f}) r {o.radius_fit:.3f} "
                                       f"-> {o.radius:.3f} m, first seen {t.first_range:.2f} m away")
            else:
                t.unseen += 1
                if not t.confirmed and t.unseen > s.tentative_scans:
                    self.tracks.remove(t)
                    self.counters["dropped_tentative"] += 1

    # ------------------------------------------------------------------ the seen grid
    def _mark_seen(self, origin, dirs, ranges, returned, obstacle, pos) -> None:
        s, g = self.settings, self.seen
        reach = np.where(returned, ranges, np.where(ranges == np.inf, s.seen_range, 0.0))
        reach = np.minimum(reach, s.seen_range)
        hit = obstacle & (ranges <= s.seen_range)
        end = origin + dirs * reach[:, None]
        K.raycast(g.cells, g.origin_x, g.origin_y, g.resolution, float(origin[0]), float(origin[1]),
                  np.ascontiguousarray(end[:, 0]), np.ascontiguousarray(end[:, 1]), np.ascontiguousarray(hit))
        K.fill_disc(g.cells, g.origin_x, g.origin_y, g.resolution, float(pos[0]), float(pos[1]),
                    s.footprint_radius, np.int8(FREE), True)

    def _mark_obstacles(self) -> None:
        g = self.seen
        for o in self.obstacles():
            K.fill_disc(g.cells, g.origin_x, g.origin_y, g.resolution, o.cx, o.cy, o.radius, np.int8(OCCUPIED), False)

    # ------------------------------------------------------------------ results
    def _published(self, t: _Track) -> MappedObstacle:
        s = self.settings
        std_c, std_r = t.std()
        radius = (t.fit[K.R] + s.inflation_sigmas * (std_c + std_r + self._pose_std) + self.lidar.accuracy)
        return MappedObstacle(t.id, float(t.fit[K.CX]), float(t.fit[K.CY]), float(t.fit[K.R]), float(radius),
                              float(radius + s.sensing_width), std_c, std_r, t.count(), t.scans, t.confirmed,
                              t.first_seen, t.first_range)

    def obstacles(self, include_tentative: bool = False) -> list[MappedObstacle]:
        """The mapped obstacles (confirmed ones; with ``include_tentative`` all), in the order mapped."""
        return [self._published(t) for t in self.tracks if t.confirmed or include_tentative]

    def rows(self) -> list[float]:
        """The confirmed obstacles as the planner's flat rows (cx, cy, r, s, ...)."""
        return [v for o in self.obstacles() for v in o.row()]


class PoseHistory:
    """The estimated poses of the last ``span`` seconds, to put a scan at the pose of its stamp
    (linear in position, normalised linear in the quaternion, the larger covariance)."""

    def __init__(self, span: float = 1.0):
        self.span = positive_number("pose history span", span)
        self._items: list[PoseEstimate] = []

    def add(self, pose: PoseEstimate) -> None:
        if self._items and pose.stamp <= self._items[-1].stamp:
            if pose.stamp == self._items[-1].stamp:
                self._items[-1] = pose
            return                               # out of order: the history only moves forward
        self._items.append(pose)
        while self._items and self._items[0].stamp < pose.stamp - self.span:
            self._items.pop(0)

    @property
    def newest(self) -> float:
        return self._items[-1].stamp if self._items else -math.inf

    def at(self, stamp: float, tolerance: float) -> PoseEstimate | None:
        """The pose at ``stamp``: interpolated between the poses around it, or the nearest one
        within ``tolerance``; None if there is none."""
        items = self._items
        for a, b in zip(items, items[1:]):
            if a.stamp <= stamp <= b.stamp:
                if b.stamp - a.stamp > 2.0 * tolerance:
                    break
                u = (stamp - a.stamp) / (b.stamp - a.stamp) if b.stamp > a.stamp else 0.0
                qb = b.orientation if float(np.dot(a.orientation, b.orientation)) >= 0.0 else -b.orientation
                q = (1.0 - u) * a.orientation + u * qb
                cov = a.position_cov if np.trace(a.position_cov) >= np.trace(b.position_cov) else b.position_cov
                return PoseEstimate(stamp, (1.0 - u) * a.position + u * b.position, q / np.linalg.norm(q), cov)
        best = min(items, key=lambda p: abs(p.stamp - stamp), default=None)
        if best is not None and abs(best.stamp - stamp) <= tolerance:
            return PoseEstimate(stamp, best.position, best.orientation, best.position_cov)
        return None
