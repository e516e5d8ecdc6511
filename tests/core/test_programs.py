"""Waypoint files: the bad/good corpus, round trips, units, shipped paper files, ``forbal plan``."""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from forbal_core import errors
from forbal_core.cli import main
from forbal_core.errors import ProgramFormatError
from forbal_core.paper_trajectories import (
    DATA_DIR,
    load_paper_trajectory,
    paper_program,
    paper_programs,
    parse_paper_name,
    shipped_formats,
)
from forbal_core.programs import MAX_WAYPOINTS, Format, Program, validate_program
from forbal_core.programs_columns import to_si
from forbal_core.programs_io import (
    MAX_FILE_BYTES,
    load_program,
    parse_program,
    save_program,
    write_program,
)
from forbal_core.robot import load_robot

CORPUS = Path(__file__).parent.parent / "data" / "programs"
MANIFEST: dict[str, Any] = json.loads((CORPUS / "manifest.json").read_text("utf-8"))
ROBOTS = {name: load_robot(name) for name in ("forbal2", "forbal5")}


def _content(case: dict[str, Any]) -> bytes:
    if "generate" in case:
        g = case["generate"]
        body = g["separator"].join(g["row"].format(i=i) for i in range(g["rows"]))
        return (g["prefix"] + body + g["suffix"]).encode("utf-8")
    return (CORPUS / case["file"]).read_bytes()


# ------------------------------------------------------------------------------- corpus
def test_manifest_lists_every_corpus_file_and_the_caps() -> None:
    assert MANIFEST["max_file_bytes"] == MAX_FILE_BYTES
    assert MANIFEST["max_waypoints"] == MAX_WAYPOINTS
    for kind in ("bad", "good"):
        listed = {c["file"] for c in MANIFEST[kind] if "generate" not in c}
        stored = {f"{kind}/{p.name}" for p in (CORPUS / kind).iterdir()}
        assert listed == stored


@pytest.mark.parametrize("case", MANIFEST["bad"], ids=lambda c: c["file"])
def test_bad_file_gets_a_precise_error(case: dict[str, Any], tmp_path: Path) -> None:
    robot = ROBOTS[case["robot"]]
    path = tmp_path / Path(case["file"]).name
    path.write_bytes(_content(case))
    expected = getattr(errors, case["error"])
    stage = "parse"
    with pytest.raises(expected) as info:
        program = load_program(path, robot=robot)
        stage = "validate"
        validate_program(program, robot)
    err = info.value
    assert stage == case["stage"]
    assert err.where == case["where"]
    assert case["message"] in err.message
    assert json.dumps(err.to_dict())  # the API can send it as is
    # The same bytes through the in-memory parser give the same verdict.
    if stage == "parse" and "generate" not in case:
        fmt: Format = "csv" if path.suffix == ".csv" else "json"
        with pytest.raises(expected) as again:
            parse_program(_content(case), fmt, robot=robot)
        assert again.value.where == err.where


@pytest.mark.parametrize("case", MANIFEST["good"], ids=lambda c: c["file"])
def test_good_file_parses_and_plans(case: dict[str, Any]) -> None:
    program = load_program(CORPUS / case["file"])  # robot inferred from the file
    assert program.robot == case["robot"] and program.space == case["space"]
    assert program.interpolation_space == case["interpolation"]
    assert len(program.t_s) == case["waypoints"]
    traj = validate_program(program, ROBOTS[case["robot"]])
    assert traj.n_samples == case["samples"]
    assert traj.duration_s == pytest.approx(case["duration_s"])


def test_units_convert_exactly_and_columns_may_be_reordered() -> None:
    p = load_program(CORPUS / "good" / "forbal2_diamond_mm.csv")
    assert p.values[0] == (0.22, 0.22) and p.values[2] == (0.42, 0.32)
    q = load_program(CORPUS / "good" / "forbal2_joint_deg.csv")
    assert q.values[0] == (math.pi / 4, math.pi / 4)
    r = load_program(CORPUS / "good" / "forbal2_bom_crlf_reordered.csv")
    assert r.t_s == (0.0, 1.0, 2.0) and r.values[1] == (0.28, 0.25)  # (x, z) whatever the order
    assert r.origin is not None and r.origin.rows == (2, 4, 5)  # blank lines are counted
    assert to_si(500.0, "ms") == 0.5 and to_si(30.0, "cm") == 0.3


# ---------------------------------------------------------------------------- round trips
def _random_program(seed: int, robot: str, space: str) -> Program:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 30))
    cols = len(ROBOTS[robot].pose_axes if space == "task" else ROBOTS[robot].joint_names)
    return Program(
        name=f"random{seed}",
        robot=robot,  # type: ignore[arg-type]
        space=space,  # type: ignore[arg-type]
        t_s=tuple(np.cumsum(rng.uniform(1e-3, 2.0, n)).tolist()),
        values=tuple(tuple(row) for row in rng.normal(size=(n, cols)).tolist()),
        interpolation="joint" if seed % 2 else "task",
        accel_time_s=float(rng.uniform(0, 1)) if seed % 3 else None,
        description="random program",
    )


def _programs() -> list[Program]:
    out = paper_programs()
    out += [load_program(CORPUS / c["file"]) for c in MANIFEST["good"]]
    out += [
        _random_program(s, r, sp)
        for s, (r, sp) in enumerate(
            [("forbal2", "task"), ("forbal2", "joint"), ("forbal5", "task"), ("forbal5", "joint")]
            * 3
        )
    ]
    return out


@pytest.mark.parametrize("program", _programs(), ids=lambda p: p.name)
def test_round_trip_parse_of_write_is_identity(program: Program) -> None:
    text = write_program(program, "json")
    assert parse_program(text, "json", name="other") == program
    # CSV is only the table: interpolation and acceleration time come from the caller.
    csv = parse_program(
        write_program(program, "csv"),
        "csv",
        robot=program.robot,
        name=program.name,
        interpolation=program.interpolation,
        accel_time_s=program.accel_time_s,
    )
    assert csv == dataclasses.replace(program, description="")


def test_writing_with_units_reads_back() -> None:
    program = _random_program(7, "forbal5", "task")
    units = {"t": "ms", "x": "mm", "y": "cm", "pitch": "deg", "yaw": "deg"}
    for fmt in ("csv", "json"):
        text = write_program(program, fmt, units=units)  # type: ignore[arg-type]
        assert "x_mm" in text and "t_ms" in text and "yaw_deg" in text
        back = parse_program(text, fmt, robot="forbal5", interpolation=program.interpolation)  # type: ignore[arg-type]
        np.testing.assert_allclose(back.t_s, program.t_s, rtol=1e-14)
        np.testing.assert_allclose(back.values, program.values, rtol=1e-13, atol=1e-15)
    with pytest.raises(ProgramFormatError, match="unit 'deg' for x"):
        write_program(program, "csv", units={"x": "deg"})


def test_save_and_load(tmp_path: Path) -> None:
    program = paper_program("forbal5", 3)
    path = save_program(program, tmp_path / "circle.json")
    assert load_program(path, robot="forbal5") == program
    with pytest.raises(ProgramFormatError, match="unknown waypoint file type"):
        load_program(tmp_path / "circle.txt")
    with pytest.raises(ProgramFormatError, match="cannot read") as info:
        load_program(tmp_path / "missing.csv")
    assert info.value.where == "file"


def test_program_model_validates_itself() -> None:
    base = paper_program("forbal2", 1)
    with pytest.raises(ProgramFormatError) as info:
        dataclasses.replace(base, t_s=(0.0, 1.0, 1.0, 3.0, 4.0))
    assert info.value.where == "waypoint 2"
    with pytest.raises(ProgramFormatError, match="2 values, need 5"):
        dataclasses.replace(base, robot="forbal5")
    with pytest.raises(ProgramFormatError) as info:
        validate_program(base, ROBOTS["forbal5"])
    assert info.value.where == "robot" and "wrong robot" in info.value.message


def test_validation_names_rows_and_counts_further_problems() -> None:
    text = "t,x,z\n0,0.3,0.2\n1,0.9,0.2\n2,0.3,0.25\n"
    program = parse_program(text, "csv")
    with pytest.raises(ProgramFormatError) as info:
        validate_program(program, ROBOTS["forbal2"])
    assert info.value.where == "row 3"
    assert "more problems" in info.value.message and info.value.allowed is None


# ------------------------------------------------------------------------ paper files
def test_shipped_files_equal_the_generator() -> None:
    folder = resources.files("forbal_core").joinpath(DATA_DIR)
    expected = set()
    for program in paper_programs():
        for fmt in shipped_formats(program):
            name = f"{program.name}.{fmt}"
            expected.add(name)
            assert folder.joinpath(name).read_text("utf-8") == write_program(program, fmt), name
        variant, number = parse_paper_name(program.name)
        assert load_paper_trajectory(variant, number) == program
        if "csv" in shipped_formats(program):
            csv = load_paper_trajectory(variant, number, fmt="csv")
            assert (csv.t_s, csv.values, csv.accel_time_s) == (
                program.t_s,
                program.values,
                program.accel_time_s,
            )
    assert {p.name for p in folder.iterdir()} == expected
    assert len(paper_programs()) == 7


def test_paper_readings() -> None:
    t1 = paper_program("forbal2", 1)
    assert t1.values == ((0.22, 0.22), (0.32, 0.32), (0.42, 0.32), (0.32, 0.22), (0.22, 0.22))
    assert t1.t_s == (0.0, 1.0, 2.0, 3.0, 4.0)
    assert paper_program("forbal2", 2).interpolation == "joint"
    eight = np.array(paper_program("forbal2", 3).values)
    assert eight.shape == (17, 2) and paper_program("forbal2", 3).t_s[-1] == 4.0
    r1 = np.hypot(*(eight[:9] - (0.235, 0.225)).T)
    r2 = np.hypot(*(eight[8:] - (0.285, 0.175)).T)
    np.testing.assert_allclose(r1, 0.025 * math.sqrt(2), atol=1e-9)
    np.testing.assert_allclose(r2, 0.025 * math.sqrt(2), atol=1e-9)
    np.testing.assert_allclose(eight[[0, 8, 16]], [[0.26, 0.2]] * 3, atol=1e-12)
    circle = np.array(paper_program("forbal2", 4).values)
    assert circle.shape == (41, 2) and tuple(circle[0]) == (0.3, 0.22)
    np.testing.assert_allclose(np.hypot(*(circle - (0.25, 0.22)).T), 0.05, atol=1e-9)
    f5 = [np.array(paper_program("forbal5", n).values) for n in (1, 2, 3)]
    np.testing.assert_array_equal(f5[0][:, [0, 2]], np.array(t1.values))
    assert np.all(f5[0][:, [1, 3, 4]] == 0.0)
    np.testing.assert_array_equal(f5[1][:, [0, 2]], circle)
    assert np.all(f5[1][:, 4] == -1.570796) and np.all(f5[1][:, 3] == 0.0)
    np.testing.assert_allclose(np.hypot(f5[2][:, 1], f5[2][:, 2] - 0.3), 0.1, atol=1e-9)
    assert np.all(f5[2][:, 0] == 0.3) and f5[2].shape == (41, 5)


@pytest.mark.parametrize(
    ("spec", "ok"),
    [
        ("paper:forbal2:4", ("forbal2", 4)),
        ("forbal5:3", ("forbal5", 3)),
        ("forbal2_traj1", ("forbal2", 1)),
        ("paper:forbal2:5", None),
        ("paper:forbal5:4", None),
        ("paper:forbal3:1", None),
        ("paper:forbal2", None),
        ("nonsense", None),
    ],
)
def test_paper_names(spec: str, ok: tuple[str, int] | None) -> None:
    if ok is None:
        with pytest.raises(ProgramFormatError):
            parse_paper_name(spec)
    else:
        assert parse_paper_name(spec) == ok
    with pytest.raises(ProgramFormatError, match="not a plain table"):
        load_paper_trajectory("forbal2", 2, fmt="csv")


# ---------------------------------------------------------------------------- forbal plan
def test_plan_command_json_summary_with_dynamics(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "paper:forbal2:4", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["feasible"] and s["samples"] == 851 and s["duration_s"] == pytest.approx(8.5)
    assert [w["shifted_t_s"] for w in s["waypoint_times"]][:3] == pytest.approx(
        [0.0, 0.4472136, 0.65]
    )
    for j in s["joints"]:
        assert 0 < j["max_abs_qd_rad_s"] < j["velocity_limit_rad_s"] == 7.0
    dyn = s["dynamics"]
    assert set(dyn) == {"none", "theoretical"}
    # The paper's finding: balancing lowers the mean joint torques and the planar moment My.
    for joint in ("q11", "q21"):
        assert (
            dyn["theoretical"]["tau_N_m"][joint]["mean_abs"]
            < dyn["none"]["tau_N_m"][joint]["mean_abs"]
        )
    assert dyn["theoretical"]["wrench"]["My"]["mean_abs"] < dyn["none"]["wrench"]["My"]["mean_abs"]
    assert dyn["theoretical"]["wrench"]["Fz"]["mean_abs"] > dyn["none"]["wrench"]["Fz"]["mean_abs"]


def test_plan_command_text_options_and_exit_codes(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    src = str(CORPUS / "good" / "forbal2_diamond_mm.csv")
    assert main(["plan", src, "--space", "joint", "--accel", "0.25", "--dt", "0.02"]) == 0
    out = capsys.readouterr().out
    assert "joint interpolation" in out and "motion 4.25 s" in out and "214 samples" in out
    assert "max |qd|" in out and "mean |My| N*m" in out and "row 6" in out
    bad = CORPUS / "bad" / "unreachable.csv"
    assert main(["plan", str(bad)]) == 1  # infeasible: summary with problems, exit 1
    assert "problem: row 3: waypoint 1" in capsys.readouterr().out
    assert main(["plan", str(CORPUS / "bad" / "nan.csv")]) == 2  # format error
    assert "row 3, column x" in capsys.readouterr().err
    assert main(["plan", "paper:forbal2:1", "--robot", "forbal5"]) == 2  # wrong robot
    path = tmp_path / "fast.csv"
    path.write_text("t,q11,q21\n0,0.5,0.8\n2,1.2,0.8\n")
    assert main(["plan", str(path), "--speed", "4", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["duration_s"] == pytest.approx(1.0)
