"""The seven trajectories of the paper's experiments as programs, and the shipped files.

Forbal-2 (tool point p_e, (x, z) in m): 1 a closed diamond through five waypoints in 4 s; 2 the
same waypoints interpolated in joint space; 3 a figure of 8 on two circles (17 waypoints, 0.25 s
apart); 4 a circle of radius 0.05 m in 8 s (41 waypoints). Forbal-5 (implement point and
pitch/yaw): 1 = Forbal-2's 1 with y = pitch = yaw = 0; 2 = Forbal-2's 4 with pitch 0 and yaw
-1.570796; 3 a circle of radius 0.1 m in the y-z plane in 8 s. All use t_a = 0.5 s.

The readings where the paper is ambiguous (trajectory 1's fifth waypoint, trajectory 3's circles,
start points and directions of the circles) are in ``docs/trajectories.md``.

``python -m forbal_core.paper_trajectories`` regenerates ``forbal_core/data/trajectories/``;
``tests/core/test_programs.py`` checks that the shipped files equal this generator's output.
"""

from __future__ import annotations

import math
import sys
from importlib import resources
from pathlib import Path

from forbal_core.errors import ProgramFormatError
from forbal_core.programs import Format, Program
from forbal_core.programs_io import parse_program, write_program
from forbal_core.robot import Variant
from forbal_core.trajectory import Space

#: The paper's acceleration time of the trapezoidal speed law, s.
PAPER_ACCEL_TIME_S = 0.5
#: Trajectory numbers per robot variant.
NUMBERS: dict[Variant, tuple[int, ...]] = {"forbal2": (1, 2, 3, 4), "forbal5": (1, 2, 3)}
#: Shipped waypoint files live here (inside the package).
DATA_DIR = "data/trajectories"
_DIGITS = 9  # nm / nrad: short, exact-looking numbers in the files


def _r(v: float) -> float:
    return round(v, _DIGITS) + 0.0  # + 0.0 turns -0.0 into 0.0


# Forbal-2 trajectory 1: the paper lists four points for "5 waypoints"; (0.32, 0.22) is the
# natural fifth (the diamond's lower corner) before returning to the start.
DIAMOND_M = ((0.22, 0.22), (0.32, 0.32), (0.42, 0.32), (0.32, 0.22), (0.22, 0.22))
# Trajectory 3: the paper's centres are 0.0707 m apart, more than twice its 0.025 m radius, yet
# both circles share the t = 2 s waypoint. Kept: the centres; both circles pass through their
# midpoint (0.26, 0.20), so r = 0.025 * sqrt(2) = 0.03536 m (the paper's 0.025 m is the centres'
# offset from the crossing along each axis). They touch there with a common tangent.
EIGHT_CENTRES_M = ((0.235, 0.225), (0.285, 0.175))
CIRCLE4_CENTRE_M, CIRCLE4_RADIUS_M = (0.25, 0.22), 0.05
CIRCLE5_CENTRE_M, CIRCLE5_RADIUS_M = (0.3, 0.0, 0.3), 0.1
FORBAL5_TRAJ2_YAW_RAD = -1.570796  # the paper's number (not exactly -pi/2)


def _diamond() -> tuple[list[float], list[tuple[float, ...]]]:
    return [float(k) for k in range(5)], [tuple(p) for p in DIAMOND_M]


def _figure_eight() -> tuple[list[float], list[tuple[float, ...]]]:
    """17 waypoints at 0.25 s: circle 1 counter-clockwise (t = 0..2), circle 2 clockwise."""
    (ax, az), (bx, bz) = EIGHT_CENTRES_M
    mx, mz = (ax + bx) / 2.0, (az + bz) / 2.0
    r = math.hypot(mx - ax, mz - az)
    a0 = math.atan2(mz - az, mx - ax)  # -45 deg: the touching point seen from centre 1
    b0 = math.atan2(mz - bz, mx - bx)  # 135 deg: seen from centre 2
    pts: list[tuple[float, ...]] = [
        (ax + r * math.cos(a0 + k * math.pi / 4), az + r * math.sin(a0 + k * math.pi / 4))
        for k in range(9)
    ]
    pts += [
        (bx + r * math.cos(b0 - k * math.pi / 4), bz + r * math.sin(b0 - k * math.pi / 4))
        for k in range(1, 9)
    ]
    return [0.25 * k for k in range(17)], pts


def _circle_xz() -> tuple[list[float], list[tuple[float, ...]]]:
    """41 waypoints at 0.2 s, from (0.30, 0.22) counter-clockwise in x-z (+x towards +z)."""
    (cx, cz), r = CIRCLE4_CENTRE_M, CIRCLE4_RADIUS_M
    th = [2.0 * math.pi * k / 40 for k in range(41)]
    pts: list[tuple[float, ...]] = [(cx + r * math.cos(a), cz + r * math.sin(a)) for a in th]
    return [0.2 * k for k in range(41)], pts


def _circle_yz() -> tuple[list[float], list[tuple[float, ...]]]:
    """41 waypoints at 0.2 s, from (0.3, 0.1, 0.3) counter-clockwise in y-z (+y towards +z)."""
    (cx, cy, cz), r = CIRCLE5_CENTRE_M, CIRCLE5_RADIUS_M
    th = [2.0 * math.pi * k / 40 for k in range(41)]
    pts: list[tuple[float, ...]] = [
        (cx, cy + r * math.cos(a), cz + r * math.sin(a), 0.0, 0.0) for a in th
    ]
    return [0.2 * k for k in range(41)], pts


def _lift(points: list[tuple[float, ...]], yaw: float) -> list[tuple[float, ...]]:
    """Forbal-2 (x, z) waypoints as Forbal-5 poses (x, 0, z, pitch 0, yaw)."""
    return [(x, 0.0, z, 0.0, yaw) for x, z in points]


_DESCRIPTIONS: dict[tuple[Variant, int], str] = {
    ("forbal2", 1): "closed diamond (0.22,0.22) (0.32,0.32) (0.42,0.32) (0.32,0.22) (0.22,0.22) "
    "m at t = 0..4 s; the fifth point (0.32,0.22) is this project's reading",
    ("forbal2", 2): "trajectory 1's waypoints interpolated in joint space",
    ("forbal2", 3): "figure of 8, 17 waypoints at 0.25 s: circle centred (0.235,0.225) m "
    "counter-clockwise for t = 0..2 s, then (0.285,0.175) m clockwise; both through their "
    "midpoint (0.26,0.20), r = 0.0354 m (the paper's 0.025 m circles cannot meet)",
    ("forbal2", 4): "circle r = 0.05 m centred (0.25,0.22) m, 8 s, 41 waypoints at 0.2 s, "
    "starting at (0.30,0.22) counter-clockwise in x-z",
    ("forbal5", 1): "Forbal-2 trajectory 1 with y = 0, pitch = 0, yaw = 0",
    ("forbal5", 2): "Forbal-2 trajectory 4 with y = 0, pitch = 0, yaw = -1.570796 rad",
    ("forbal5", 3): "circle r = 0.1 m in the y-z plane centred (0.3,0,0.3) m, 8 s, 41 waypoints "
    "at 0.2 s, pitch = yaw = 0, starting at y = +0.1 m counter-clockwise (+y towards +z)",
}


def _check_key(robot: str, number: int) -> tuple[Variant, int]:
    if (
        robot not in NUMBERS
        or number not in NUMBERS["forbal5" if robot == "forbal5" else "forbal2"]
    ):
        allowed = [f"{v}:{n}" for v, ns in NUMBERS.items() for n in ns]
        raise ProgramFormatError(
            f"no paper trajectory {robot}:{number}; allowed: {', '.join(allowed)}",
            value=f"{robot}:{number}",
            allowed=allowed,
            where="name",
        )
    return ("forbal5" if robot == "forbal5" else "forbal2"), number


def paper_program(robot: str, number: int) -> Program:
    """Generate the paper's trajectory ``number`` for ``robot`` (``"forbal2"``/``"forbal5"``).

    Raises:
        ProgramFormatError: No such trajectory.
    """
    variant, number = _check_key(robot, number)
    interpolation: Space = "task"
    if variant == "forbal2":
        t, pts = {1: _diamond, 2: _diamond, 3: _figure_eight, 4: _circle_xz}[number]()
        interpolation = "joint" if number == 2 else "task"
    elif number == 1:
        t, pts = _diamond()
        pts = _lift(pts, 0.0)
    elif number == 2:
        t, pts = _circle_xz()
        pts = _lift(pts, FORBAL5_TRAJ2_YAW_RAD)
    else:
        t, pts = _circle_yz()
    return Program(
        name=f"{variant}_traj{number}",
        robot=variant,
        space="task",
        t_s=tuple(_r(v) for v in t),
        values=tuple(tuple(_r(v) for v in p) for p in pts),
        interpolation=interpolation,
        accel_time_s=PAPER_ACCEL_TIME_S,
        description=f"Paper, {variant} trajectory {number}: {_DESCRIPTIONS[(variant, number)]}",
    )


def paper_programs() -> list[Program]:
    """All seven, Forbal-2 1-4 then Forbal-5 1-3."""
    return [paper_program(v, n) for v, ns in NUMBERS.items() for n in ns]


def shipped_formats(program: Program) -> tuple[Format, ...]:
    """JSON always; CSV too when the file is a plain table (task-space interpolation)."""
    return ("json", "csv") if program.interpolation_space == program.space else ("json",)


def parse_paper_name(spec: str) -> tuple[Variant, int]:
    """``"paper:forbal2:4"``, ``"forbal2:4"`` or ``"forbal2_traj4"`` -> ``("forbal2", 4)``.

    Raises:
        ProgramFormatError: Not such a name, or no such trajectory.
    """
    text = spec.strip().lower().removeprefix("paper:")
    robot, sep, num = text.partition(":")
    if not sep:
        robot, sep, num = text.partition("_traj")
    if not sep or not num.isdigit():
        raise ProgramFormatError(
            f"{spec!r}: not a paper trajectory name (e.g. paper:forbal2:4)",
            value=spec,
            where="name",
        )
    return _check_key(robot, int(num))


def load_paper_trajectory(robot: str, number: int, *, fmt: Format = "json") -> Program:
    """Load a shipped paper trajectory file (JSON by default; CSV where one is shipped).

    Raises:
        ProgramFormatError: No such trajectory or no such file format for it.
    """
    variant, number = _check_key(robot, number)
    name = f"{variant}_traj{number}.{fmt}"
    ref = resources.files("forbal_core").joinpath(f"{DATA_DIR}/{name}")
    if not ref.is_file():
        raise ProgramFormatError(
            f"no shipped file {name} (trajectory {number} of {variant} is not a plain table)",
            value=name,
            where="name",
        )
    accel = PAPER_ACCEL_TIME_S if fmt == "csv" else None
    return parse_program(
        ref.read_bytes(), fmt, robot=variant, name=name[: -len(fmt) - 1], accel_time_s=accel
    )


def write_paper_files(directory: str | Path) -> list[Path]:
    """Write every paper trajectory file into ``directory``; returns the paths written."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for program in paper_programs():
        for fmt in shipped_formats(program):
            path = out / f"{program.name}.{fmt}"
            path.write_text(write_program(program, fmt), encoding="utf-8")
            paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    """Regenerate the shipped files (default: the package's data directory)."""
    args = sys.argv[1:] if argv is None else argv
    target = Path(args[0]) if args else Path(__file__).parent / DATA_DIR
    for path in write_paper_files(target):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
