"""Workspace of Forbal-2 (an x-z area) and Forbal-5 (a toroid swept by q0), three ways.

* ``exact_workspace``: the joint limits make a convex polygon in (q11, q21) (box of the actuated
  limits, the strip of the interior angle q12 = q22 = q11 + q21, and on Forbal-5 the band
  q3 = -q11 - pitch inside its limits). IK has one branch, so fk maps this region one-to-one onto
  the workspace and its boundary onto the workspace boundary: the outline is fk of the densely
  sampled joint-space boundary and the area its shoelace area.
* ``sample_workspace``: a grid of task-space points, each checked by
  :func:`forbal_core.kinematics.reachability` (independent of the polygon argument).
* ``ray_workspace``: the paper's method: from the default configuration q11 = q21 = 45 deg, move
  at constant velocity along rays spaced 10 deg apart until a limit is hit; the hit points form a
  star-shaped polygon.

Forbal-5: the cross-section is the implement point's reachable set in its own plane
``(x_B, z)`` at q0 = 0 (x_B along the mount's x axis; the plane is y = ``implement_y_m``,
2.1 mm beside the axis on the authors' arm) at a fixed pitch (default 0, implement level); yaw
does not move the implement point. The volume is the solid swept by q0 over its limits:
``V = dq0 * integral(x_B dA)`` (Pappus; for a plane parallel to the axis but off it, the swept
volume rate is still ``x_B dA dq0``, the normal component of the motion).

Reach figures of a workspace: ``span_m`` (largest distance between two reachable points: the
reading of the paper's "maximum reach 0.605 m", see ``docs/kinematics.md``), the largest
distance from p_b and from O.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

from forbal_core.errors import KinematicsError
from forbal_core.kinematics import fk, reachability
from forbal_core.robot import Robot

Array = NDArray[np.float64]

#: The paper's default configuration for the ray method, (q11, q21) rad.
DEFAULT_Q_RAD = (np.pi / 4, np.pi / 4)
#: Paper figures (section "Prototype"): Forbal-2 area, Forbal-5 volume, maximum reach.
PAPER_AREA_M2 = 0.081
PAPER_VOLUME_M3 = 0.102
PAPER_MAX_REACH_M = 0.605


@dataclass(frozen=True)
class WorkspaceResult:
    """A workspace estimate.

    Attributes:
        robot: Robot name.
        method: ``"exact"``, ``"grid"`` or ``"rays"``.
        area_m2: Area of the Forbal-2 workspace / the Forbal-5 cross-section, m^2.
        volume_m3: Forbal-5 toroid volume over the q0 limits, m^3 (None on Forbal-2).
        volume_full_turn_m3: Forbal-5 volume for a full q0 turn (2 pi), m^3 (None on Forbal-2).
        span_m: Largest distance between two reachable points, m (= ``max_reach_m``).
        reach_from_base_m: Largest distance of a reachable point from p_b, m.
        reach_from_origin_m: Largest distance of a reachable point from O, m.
        centroid_m: ``(2,)`` centroid (x or x_B, z) of the area, m.
        points_m: ``(K, 2)`` the points behind the estimate: reachable grid-cell centres (grid),
            ray hit points (rays) or the outline (exact), x-z (Forbal-5: x_B-z), m.
        outline_m: ``(N, 2)`` boundary polygon (exact, rays) or None (grid).
        resolution_m: Grid spacing (grid) or ray step (rays), m; None for exact.
        pitch_rad: Forbal-5 cross-section pitch (None on Forbal-2).
        tool_extension_m: l_e of the robot the estimate was made for, m.
    """

    robot: str
    method: str
    area_m2: float
    volume_m3: float | None
    volume_full_turn_m3: float | None
    span_m: float
    reach_from_base_m: float
    reach_from_origin_m: float
    centroid_m: Array
    points_m: Array = field(repr=False)
    outline_m: Array | None = field(repr=False)
    resolution_m: float | None
    pitch_rad: float | None
    tool_extension_m: float

    @property
    def max_reach_m(self) -> float:
        """The paper's "maximum reach": the workspace span (largest point-to-point distance)."""
        return self.span_m

    def summary(self) -> dict[str, float | str | None]:
        """The scalar figures as a JSON-friendly dict."""
        return {
            "robot": self.robot,
            "method": self.method,
            "area_m2": self.area_m2,
            "volume_m3": self.volume_m3,
            "volume_full_turn_m3": self.volume_full_turn_m3,
            "max_reach_m": self.max_reach_m,
            "reach_from_base_m": self.reach_from_base_m,
            "reach_from_origin_m": self.reach_from_origin_m,
            "centroid_x_m": float(self.centroid_m[0]),
            "centroid_z_m": float(self.centroid_m[1]),
            "resolution_m": self.resolution_m,
            "pitch_rad": self.pitch_rad,
            "tool_extension_m": self.tool_extension_m,
        }


def with_tool_extension(robot: Robot, tool_extension_m: float) -> Robot:
    """A copy of ``robot`` with another l_e (e.g. 0 for the paper's workspace point p_c)."""
    if not 0.0 <= tool_extension_m <= 1.0:
        raise KinematicsError(
            f"tool extension {tool_extension_m} m: must be in [0, 1] m",
            value=tool_extension_m,
            allowed=(0.0, 1.0),
        )
    geometry = robot.geometry.model_copy(update={"tool_extension_m": float(tool_extension_m)})
    return robot.model_copy(update={"geometry": geometry})


# ------------------------------------------------------------------------------ joint region
def _half_planes(robot: Robot, pitch_rad: float, k: int) -> list[tuple[float, float, float]]:
    """Joint-limit half-planes ``a11*q11 + a21*q21 <= b`` (band k of the wrapped q3 limit)."""
    lim = robot.q_limits_rad
    i = robot.joint_names.index("q11")
    (lo11, hi11), (lo21, hi21) = lim[i], lim[i + 1]
    lo, hi = robot.interior_limits_rad
    hp = [(-1.0, 0.0, -lo11), (1.0, 0.0, hi11), (0.0, -1.0, -lo21), (0.0, 1.0, hi21)]
    hp += [(-1.0, -1.0, -lo), (1.0, 1.0, hi)]
    if robot.is_spatial:
        # q3 = wrap(-q11 - pitch) in [lo3, hi3]  <=>  q11 in [-hi3, -lo3] - pitch + 2 pi k.
        lo3, hi3 = lim[3]
        shift = 2.0 * np.pi * k - pitch_rad
        hp += [(-1.0, 0.0, hi3 - shift), (1.0, 0.0, -lo3 + shift)]
    return hp


def _clip(poly: Array, a: float, c: float, b: float) -> Array:
    """Sutherland-Hodgman: the part of convex polygon ``poly`` with a*x + c*y <= b."""
    if poly.shape[0] == 0:
        return poly
    out: list[Array] = []
    s = poly @ np.array([a, c]) - b
    for i in range(poly.shape[0]):
        j = (i + 1) % poly.shape[0]
        if s[i] <= 0.0:
            out.append(poly[i])
        if (s[i] < 0.0 < s[j]) or (s[j] < 0.0 < s[i]):
            t = s[i] / (s[i] - s[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out).reshape(-1, 2)


def joint_regions(robot: Robot, *, pitch_rad: float = 0.0) -> list[Array]:
    """The convex polygons of (q11, q21) inside every joint limit, counter-clockwise.

    Forbal-2 has one; Forbal-5 at a pitch near +-pi can have two (the wrapped q3 limit).

    Returns:
        A list of ``(M, 2)`` vertex arrays, rad.
    """
    lim = robot.q_limits_rad
    i = robot.joint_names.index("q11")
    (lo11, hi11), (lo21, hi21) = lim[i], lim[i + 1]
    box = np.array([[lo11, lo21], [hi11, lo21], [hi11, hi21], [lo11, hi21]])
    regions = []
    for k in (-1, 0, 1) if robot.is_spatial else (0,):
        poly = box
        for a, c, b in _half_planes(robot, pitch_rad, k):
            poly = _clip(poly, a, c, b)
        if poly.shape[0] >= 3 and _shoelace(poly) > 1e-12:
            regions.append(poly)
    return regions


def _densify(poly: Array, max_step: float) -> Array:
    """Closed polygon with points at most ``max_step`` apart (the first vertex not repeated)."""
    pts = []
    for i in range(poly.shape[0]):
        a, b = poly[i], poly[(i + 1) % poly.shape[0]]
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / max_step)))
        t = np.arange(n)[:, None] / n
        pts.append(a + t * (b - a))
    return np.vstack(pts)


def _plane_points(robot: Robot, q2: Array, pitch_rad: float) -> Array:
    """(x, z) (Forbal-5: (x_B, z) at q0 = 0) of the pose point for (q11, q21) rows."""
    if not robot.is_spatial:
        return fk(robot, q2)
    n = q2.shape[0]
    q = np.column_stack([np.zeros(n), q2, -q2[:, 0] - pitch_rad, np.zeros(n)])
    return fk(robot, q)[:, [0, 2]]


def workspace_outlines(
    robot: Robot, *, pitch_rad: float = 0.0, max_step_rad: float = 0.002
) -> list[Array]:
    """Exact boundary polygons of the workspace (Forbal-5: the cross-section at ``pitch_rad``).

    Returns:
        One ``(N, 2)`` array of x-z points (Forbal-5: x_B-z, x_B = distance from the mount axis)
        per joint region, m.
    """
    return [
        _plane_points(robot, _densify(p, max_step_rad), pitch_rad)
        for p in joint_regions(robot, pitch_rad=pitch_rad)
    ]


def workspace_outline(
    robot: Robot, *, pitch_rad: float = 0.0, max_step_rad: float = 0.002
) -> Array:
    """The workspace boundary polygon for drawing, ``(N, 2)`` x-z (Forbal-5: x_B-z) points, m.

    If the region has several pieces (Forbal-5 at a pitch near +-pi) they are separated by a
    row of NaN. Empty ``(0, 2)`` if nothing is reachable.
    """
    parts = workspace_outlines(robot, pitch_rad=pitch_rad, max_step_rad=max_step_rad)
    if not parts:
        return np.zeros((0, 2))
    gap = np.full((1, 2), np.nan)
    out = [parts[0]]
    for p in parts[1:]:
        out += [gap, p]
    return np.vstack(out)


# ------------------------------------------------------------------------------ measures
def _shoelace(p: Array) -> float:
    x, z = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def _area_moments(p: Array) -> tuple[float, Array]:
    """Area and centroid of a simple polygon (either orientation)."""
    x, z = p[:, 0], p[:, 1]
    x1, z1 = np.roll(x, -1), np.roll(z, -1)
    cr = x * z1 - x1 * z
    a = 0.5 * float(cr.sum())
    c = np.array([((x + x1) * cr).sum(), ((z + z1) * cr).sum()]) / (6.0 * a)
    return abs(a), c


def _span(points: Array) -> float:
    pts = points[np.isfinite(points).all(axis=1)]
    if pts.shape[0] < 3:
        return 0.0
    with contextlib.suppress(QhullError):  # degenerate (collinear) sets: use every point
        pts = pts[ConvexHull(pts).vertices]
    return float(pdist(pts).max())


def _q0_span(robot: Robot) -> float:
    lo, hi = robot.joint_limits_rad["q0"]
    return float(min(hi - lo, 2.0 * np.pi))


def _result(
    robot: Robot,
    method: str,
    area: float,
    centroid: Array,
    points: Array,
    outline: Array | None,
    resolution: float | None,
    pitch_rad: float,
) -> WorkspaceResult:
    pb = np.asarray(robot.geometry.base_point_m, dtype=float)
    finite = points[np.isfinite(points).all(axis=1)]
    volume = full = None
    if robot.is_spatial:
        moment = area * float(centroid[0])  # integral of x_B dA
        volume, full = _q0_span(robot) * moment, 2.0 * np.pi * moment
    return WorkspaceResult(
        robot=robot.name,
        method=method,
        area_m2=area,
        volume_m3=volume,
        volume_full_turn_m3=full,
        span_m=_span(finite),
        reach_from_base_m=float(np.linalg.norm(finite - pb, axis=1).max(initial=0.0)),
        reach_from_origin_m=float(np.linalg.norm(finite, axis=1).max(initial=0.0)),
        centroid_m=centroid,
        points_m=points,
        outline_m=outline,
        resolution_m=resolution,
        pitch_rad=pitch_rad if robot.is_spatial else None,
        tool_extension_m=robot.geometry.tool_extension_m,
    )


# ------------------------------------------------------------------------------ three methods
def exact_workspace(
    robot: Robot, *, pitch_rad: float = 0.0, max_step_rad: float = 0.001
) -> WorkspaceResult:
    """Workspace from the exact boundary (fk of the joint-limit polygon's boundary).

    Raises:
        KinematicsError: Forbal-5 cross-section crossing the mount axis (Pappus would not apply).
    """
    parts = workspace_outlines(robot, pitch_rad=pitch_rad, max_step_rad=max_step_rad)
    if not parts:
        return _result(robot, "exact", 0.0, np.full(2, np.nan), np.zeros((0, 2)), None, None, 0.0)
    moments = [_area_moments(p) for p in parts]
    area = sum(a for a, _ in moments)
    centroid = sum(a * c for a, c in moments) / area
    outline = workspace_outline(robot, pitch_rad=pitch_rad, max_step_rad=max_step_rad)
    if robot.is_spatial and np.nanmin(outline[:, 0]) < 0.0:
        raise KinematicsError(
            f"{robot.name}: the cross-section at pitch {pitch_rad} rad crosses the mount axis "
            f"(x_B min {np.nanmin(outline[:, 0]):.4g} m); the toroid volume is undefined",
            value=float(np.nanmin(outline[:, 0])),
            allowed=(0.0, None),
        )
    return _result(robot, "exact", area, np.asarray(centroid), outline, outline, None, pitch_rad)


def _plane_reachable(robot: Robot, xz: Array, pitch_rad: float) -> NDArray[np.bool_]:
    """Reachability of plane points (Forbal-5: implement point at (x_B, y4, z) at q0 = 0, in the
    plane y4 = ``geometry.implement_y_m`` the implement point moves in, given pitch)."""
    if not robot.is_spatial:
        return reachability(robot, xz).ok
    n = xz.shape[:-1]
    y4 = np.full(n, robot.geometry.implement_y_m)
    poses = np.stack([xz[..., 0], y4, xz[..., 1], np.full(n, pitch_rad), np.zeros(n)], axis=-1)
    # A pitch of +-pi/2 is singular for yaw only; the implement point is still reached.
    return reachability(robot, poses, singular_pitch_cos=0.0).ok


def _reach_radius(robot: Robot) -> float:
    g = robot.geometry
    return 2.0 * g.link_length_m + g.tool_extension_m + float(np.linalg.norm(g.implement_offset_m))


def sample_workspace(
    robot: Robot, *, resolution_m: float = 0.002, pitch_rad: float = 0.0
) -> WorkspaceResult:
    """Workspace by checking a square grid of points with the IK (cell centres).

    Args:
        robot: The robot model.
        resolution_m: Grid spacing, m (each reachable cell counts ``resolution_m**2``).
        pitch_rad: Forbal-5 cross-section pitch.

    Returns:
        A :class:`WorkspaceResult` with ``points_m`` the reachable cell centres.
    """
    if not 1e-4 <= resolution_m <= 0.1:
        raise KinematicsError(
            f"resolution {resolution_m} m: must be in [0.0001, 0.1] m",
            value=resolution_m,
            allowed=(1e-4, 0.1),
        )
    pbx, pbz = robot.geometry.base_point_m
    R = _reach_radius(robot)
    x_lo = max(pbx - R, 0.0) if robot.is_spatial else pbx - R
    x = np.arange(x_lo + resolution_m / 2, pbx + R, resolution_m)
    z = np.arange(pbz - R + resolution_m / 2, pbz + R, resolution_m)
    X, Z = np.meshgrid(x, z, indexing="ij")
    xz = np.stack([X, Z], axis=-1)
    ok = _plane_reachable(robot, xz, pitch_rad)
    pts = xz[ok]
    dA = resolution_m * resolution_m
    area = pts.shape[0] * dA
    centroid = pts.mean(axis=0) if pts.shape[0] else np.full(2, np.nan)
    return _result(robot, "grid", area, centroid, pts, None, resolution_m, pitch_rad)


def ray_workspace(
    robot: Robot,
    *,
    spacing_deg: float = 10.0,
    start_q_rad: tuple[float, float] = DEFAULT_Q_RAD,
    pitch_rad: float = 0.0,
    step_m: float = 5e-4,
) -> WorkspaceResult:
    """The paper's ray method: straight constant-velocity task-space rays from a start pose.

    From the pose point at ``(q11, q21) = start_q_rad`` (paper: 45 deg each; Forbal-5 with
    q0 = 0 and the given pitch) move along rays spaced ``spacing_deg`` apart until the first
    unreachable point (found with ``step_m`` steps, then bisected to 1e-9 m). The hit points
    form a star-shaped polygon; its area is the estimate. Concave parts of the workspace that
    a ray leaves and re-enters are missed, and the polygon cuts corners between rays.
    """
    if not 0.1 <= spacing_deg <= 90.0:
        raise KinematicsError(
            f"ray spacing {spacing_deg} deg: must be in [0.1, 90] deg",
            value=spacing_deg,
            allowed=(0.1, 90.0),
        )
    q = np.asarray(start_q_rad, dtype=float)
    p0 = _plane_points(robot, q[None, :], pitch_rad)[0]
    if not bool(_plane_reachable(robot, p0, pitch_rad)):
        raise KinematicsError(
            f"{robot.name}: ray start (q11, q21) = {tuple(q)} rad is outside the limits",
            value=q.tolist(),
        )
    th = np.deg2rad(np.arange(0.0, 360.0 - 1e-9, spacing_deg))
    d = np.stack([np.cos(th), np.sin(th)], axis=-1)
    t = np.arange(0.0, 2.0 * _reach_radius(robot) + step_m, step_m)
    ok = _plane_reachable(robot, p0 + t[None, :, None] * d[:, None, :], pitch_rad)
    first_bad = np.argmin(ok, axis=1)  # every ray leaves: t spans the whole reach disc
    lo, hi = t[first_bad - 1], t[first_bad]
    for _ in range(40):  # bisection on [last reachable, first unreachable]
        mid = 0.5 * (lo + hi)
        good = _plane_reachable(robot, p0 + mid[:, None] * d, pitch_rad)
        lo, hi = np.where(good, mid, lo), np.where(good, hi, mid)
    hits = p0 + lo[:, None] * d
    area, centroid = _area_moments(hits)
    return _result(robot, "rays", area, centroid, hits, hits, step_m, pitch_rad)
