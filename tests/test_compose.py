"""docker-compose.yml and the Dockerfile, checked without a Docker engine (none runs here).

The compose file is read with PyYAML when it is installed, else with the small block-YAML reader
below (the file keeps to that subset: block mappings and sequences, JSON-style flow sequences,
quoted or plain scalars, comments); both readings must agree when both exist. Every service's
command is parsed by the real ``forbal`` argument parser (``forbal_core.cli.build_parser``, with
the ``serve`` and ``console`` hooks registered if this checkout's cli.py lacks them), so a
renamed option or subcommand fails here. The commented hardware variant is uncommented and
checked the same way.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

import pytest

from forbal_core.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"


# ---------------------------------------------------------------------------- YAML subset
def _strip_comment(line: str) -> str:
    out, quote = [], ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            break
        out.append(ch)
    return "".join(out).rstrip()


def _scalar(text: str) -> Any:
    t = text.strip()
    if t.startswith("[") or t.startswith("{") or t.startswith('"'):
        return json.loads(t)
    if t.startswith("'") and t.endswith("'"):
        return t[1:-1].replace("''", "'")
    if re.fullmatch(r"-?\d+", t):
        return int(t)
    if t in ("true", "false"):
        return t == "true"
    if t in ("null", "~", ""):
        return None
    return t


def load_block_yaml(text: str) -> Any:
    """Parse the block-YAML subset described in the module docstring."""
    lines = [
        (len(raw) - len(raw.lstrip(" ")), s.strip())
        for raw in text.splitlines()
        if (s := _strip_comment(raw)).strip()
    ]

    def block(i: int, indent: int) -> tuple[Any, int]:
        if lines[i][1].startswith("- "):
            seq: list[Any] = []
            while i < len(lines) and lines[i][0] == indent and lines[i][1].startswith("- "):
                seq.append(_scalar(lines[i][1][2:]))
                i += 1
            return seq, i
        mapping: dict[str, Any] = {}
        while i < len(lines) and lines[i][0] == indent:
            key, sep, rest = lines[i][1].partition(":")
            assert sep, f"not a mapping line: {lines[i][1]!r}"
            i += 1
            if rest.strip():
                mapping[key.strip()] = _scalar(rest)
            elif i < len(lines) and lines[i][0] > indent:
                mapping[key.strip()], i = block(i, lines[i][0])
            else:
                mapping[key.strip()] = None
        return mapping, i

    doc, end = block(0, lines[0][0])
    assert end == len(lines), f"unparsed line: {lines[end][1]!r}"
    return doc


def load_compose(text: str) -> Any:
    doc = load_block_yaml(text)
    try:
        import yaml  # type: ignore[import-untyped]
    except ModuleNotFoundError:
        return doc
    assert yaml.safe_load(text) == doc  # the subset reader reads it as YAML does
    return doc


def hardware_variant() -> dict[str, Any]:
    """The commented hardware ``backend`` service, uncommented."""
    text = COMPOSE.read_text()
    start = text.index("#  backend:")
    block = [ln[1:] for ln in text[start:].splitlines() if ln.startswith("#  ")]
    service: dict[str, Any] = load_block_yaml("\n".join(block))["backend"]
    return service


# --------------------------------------------------------------------------------- parser
def forbal_parser() -> argparse.ArgumentParser:
    """``forbal``'s real parser; the serve/console hooks are added if cli.py does not yet."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "serve" not in sub.choices:
        from backend.cli_serve import register as register_serve

        register_serve(sub)
    if "console" not in sub.choices:
        from frontend.cli_console import register as register_console

        register_console(sub)
    return parser


def parse_command(command: list[str]) -> argparse.Namespace:
    assert command[0] == "forbal", command
    try:
        return forbal_parser().parse_args(command[1:])
    except SystemExit as exc:  # argparse exits on an unknown option or subcommand
        raise AssertionError(f"not a valid forbal command: {command}") from exc


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    doc: dict[str, Any] = load_compose(COMPOSE.read_text())
    return doc


# ---------------------------------------------------------------------------------- tests
def test_services_share_one_image_and_the_data_volume(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert set(services) == {"backend", "frontend"}
    assert services["backend"]["image"] == services["frontend"]["image"]
    assert services["backend"]["build"] == "."
    assert "forbal-data" in compose["volumes"]
    mounts = services["backend"]["volumes"]
    assert "forbal-data:/data" in mounts


def test_commands_are_real_forbal_subcommands(compose: dict[str, Any]) -> None:
    from backend.cli_serve import run as run_serve
    from frontend.cli_console import run_console

    back = parse_command(compose["services"]["backend"]["command"])
    assert back.command == "serve" and back.func is run_serve
    assert back.host == "0.0.0.0" and back.data_dir == "/data" and back.port == 8000
    front = parse_command(compose["services"]["frontend"]["command"])
    assert front.command == "console" and front.func is run_console
    assert front.backend == f"http://backend:{back.port}" and front.host == "0.0.0.0"
    published = compose["services"]["frontend"]["ports"][0].split(":")
    assert int(published[1]) == front.port


def test_health_checks_probe_the_api(compose: dict[str, Any]) -> None:
    for name in ("backend", "frontend"):
        hc = compose["services"][name]["healthcheck"]
        assert hc["test"][0] == "CMD" and "/api/health" in " ".join(hc["test"])
        assert hc["retries"] >= 1
    assert compose["services"]["frontend"]["depends_on"]["backend"]["condition"] == (
        "service_healthy"
    )


def test_a_token_is_required_off_loopback(compose: dict[str, Any]) -> None:
    """The backend refuses a non-loopback bind without a token: compose must demand one."""
    from backend.config import Settings, SettingsError

    for name in ("backend", "frontend"):
        assert ":?" in compose["services"][name]["environment"]["FORBAL_TOKEN"]
    with pytest.raises(SettingsError, match="token"):
        Settings.load(env={}, host="0.0.0.0")
    Settings.load(env={"FORBAL_TOKEN": "a-long-enough-token"}, host="0.0.0.0")


def test_hardware_variant_maps_the_u2d2_and_selects_dynamixel() -> None:
    hw = hardware_variant()
    args = parse_command(hw["command"])
    assert args.command == "serve" and args.driver == "dynamixel"
    assert args.serial_port == "/dev/ttyUSB0"
    assert "/dev/ttyUSB0:/dev/ttyUSB0" in hw["devices"]
    assert "forbal-data:/data" in hw["volumes"]
    assert "/api/health" in " ".join(hw["healthcheck"]["test"])


def test_dockerfile_installs_the_package_and_serves_by_default() -> None:
    text = DOCKERFILE.read_text()
    assert re.search(r"^FROM python:3\.11", text, re.M)
    # Installed from the lock, with the uv the Makefile bootstraps, not re-resolved.
    syncs = re.findall(r"uv sync ([^\n\\&]*)", text)
    assert syncs and all("--frozen" in s for s in syncs), syncs
    assert any("--no-editable" in s for s in syncs), syncs
    assert "COPY pyproject.toml uv.lock" in text
    (uv_image,) = re.findall(r'pip install "uv==([0-9.]+)"', text)
    (uv_make,) = re.findall(r"^UV_VERSION\s*:=\s*(\S+)$", (ROOT / "Makefile").read_text(), re.M)
    assert uv_image == uv_make
    for pkg in ("forbal_core", "backend", "frontend"):
        assert f"COPY {pkg} ./{pkg}" in text
    cmd = json.loads(re.search(r"^CMD (\[.*\])$", text, re.M).group(1))  # type: ignore[union-attr]
    assert parse_command(cmd).command == "serve"
    exposed = re.search(r"^EXPOSE (.*)$", text, re.M).group(1).split()  # type: ignore[union-attr]
    assert {"8000", "8080"} <= set(exposed)


def test_the_subset_reader_rejects_what_it_cannot_read() -> None:
    with pytest.raises(AssertionError):
        load_block_yaml("a:\n  b: 1\n c: 2\n")  # inconsistent indentation
    assert load_block_yaml("a:\n  - 'x'\n  - \"y\"\nb: [1, 2]\n") == {"a": ["x", "y"], "b": [1, 2]}
