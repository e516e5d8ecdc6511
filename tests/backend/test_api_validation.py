"""Bad input never gets a 500, through a real server: ids beyond SQLite's 64-bit range on every
``{id}`` route of the OpenAPI description (404: they name nothing) and in bodies and queries
(422), and values the robot model refuses deep inside a handler (422 naming the field)."""

from __future__ import annotations

import re
from typing import Any

import httpx
import pytest

from tests.backend.conftest import LiveServer, error_of, snapshot_of_store

pytestmark = pytest.mark.timeout(300)

MAX_ID = 2**63 - 1
TOO_BIG = (2**63, 2**64, 10**30)
PROGRAM = {"name": "v", "space": "joint", "waypoints": [{"t_s": 0.0, "values": [0.0, 0.0]}]}


def _id_routes(client: httpx.Client) -> list[tuple[str, str]]:
    """``(method, path template)`` of every operation with an ``{..._id}`` path parameter."""
    spec: dict[str, Any] = client.get("/openapi.json").json()
    out = []
    for path, ops in spec["paths"].items():
        if re.search(r"\{\w+_id\}", path):
            out += [(m.upper(), path) for m in ops if m in ("get", "post", "put", "delete")]
    return out


def _body_for(method: str, path: str) -> dict[str, Any] | None:
    if method == "PUT" and path == "/api/programs/{program_id}":
        return PROGRAM
    if path.endswith("/waypoints"):
        return {"values": [0.0, 0.0], "t_s": 5.0}
    return None


def test_every_id_route_answers_404_beyond_64_bits(live_server: LiveServer) -> None:
    ctl = live_server.controller("ids")
    routes = _id_routes(ctl)
    assert len(routes) >= 12, routes  # programs, runs and experiments
    before = snapshot_of_store(ctl)
    for method, template in routes:
        for value in (*TOO_BIG, 0, -1):
            path = re.sub(r"\{\w+_id\}", str(value), template)
            r = ctl.request(method, path, json=_body_for(method, template), timeout=120)
            assert r.status_code == 404, (method, path, r.status_code, r.text)
            err = error_of(r)
            assert err["type"] == "NotFoundError", err
            if value in TOO_BIG:
                assert str(value) in err["message"] and err["allowed"] == [1, MAX_ID], err
        # the largest id SQLite holds is a valid id that names nothing (the store says so)
        path = re.sub(r"\{\w+_id\}", str(MAX_ID), template)
        r = ctl.request(method, path, json=_body_for(method, template), timeout=120)
        assert r.status_code == 404, (method, path, r.text)
    assert snapshot_of_store(ctl) == before


def test_ids_in_bodies_and_queries_beyond_64_bits_are_422(live_server: LiveServer) -> None:
    ctl = live_server.controller("ids")
    before = snapshot_of_store(ctl)
    cases: list[tuple[str, str, dict[str, Any] | None, str]] = []
    for big in TOO_BIG:
        cases += [
            ("POST", "/api/runs", {"program_id": big}, "body.program_id"),
            ("POST", "/api/plan", {"program_id": big}, "body.program_id"),
            (
                "POST",
                "/api/balance/advise",
                {"mass_kg": 0.1, "com_m": [0, 0, 0], "program_id": big},
                "body.program_id",
            ),
            ("GET", f"/api/runs?program_id={big}", None, "query.program_id"),
            ("GET", f"/api/runs/compare?a={big}&b=1", None, "query.a"),
            ("GET", f"/api/runs/compare?a=1&b={big}", None, "query.b"),
            ("POST", "/api/experiments", {"programs": [{"program_id": big}]}, "programs.0"),
        ]
    for method, path, body, where in cases:
        r = ctl.request(method, path, json=body, timeout=120)
        assert r.status_code == 422, (method, path, r.text)
        err = error_of(r)
        assert err["where"].startswith(where), (path, err)
    assert snapshot_of_store(ctl) == before


def test_values_the_model_refuses_are_422_naming_the_field(live_server: LiveServer) -> None:
    c = live_server.client()
    for body, where, words in (
        (
            {"mass_kg": 1e9, "com_m": [0.0, 0.0, 0.0]},
            "mass_kg",
            "1000000000.0 kg must be >= 0 and <= 50 kg",
        ),
        ({"mass_kg": 50.5, "com_m": [0.0, 0.0, 0.0]}, "mass_kg", "<= 50 kg"),
        ({"mass_kg": -1.0, "com_m": [0.0, 0.0, 0.0]}, "mass_kg", "-1.0 kg must be >= 0"),
        (
            {"mass_kg": 0.1, "com_m": [0.0, 0.0, 0.0], "inertia_kg_m2": [1.0, 1.0, 5.0]},
            "inertia_kg_m2",
            "triangle inequality",
        ),
        (
            {"mass_kg": 0.1, "com_m": [0.0, 0.0, 0.0], "inertia_kg_m2": [-1.0, 1.0, 1.0]},
            "inertia_kg_m2",
            "positive semi-definite",
        ),
    ):
        r = c.post("/api/balance/advise", json=body)
        assert r.status_code == 422, (body, r.text)
        err = error_of(r)
        assert err["where"] == where and words in err["message"], err
    ok = c.post("/api/balance/advise", json={"mass_kg": 0.2, "com_m": [0.0, 0.0, 0.0]})
    assert ok.status_code == 200, ok.text
