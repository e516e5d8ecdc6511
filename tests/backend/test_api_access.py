"""Access rules through a real server started with an operator token and a short lease:
viewers can only watch, one client holds control, takeover, expiry, release, e-stop for all."""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import httpx
import pytest
from websockets.sync.client import connect

from tests.backend.conftest import LiveServer, error_of

pytestmark = pytest.mark.timeout(120)

TOKEN = "s3cret-operator-token"
#: Short enough to watch expire, long enough that a renewal 0.3 of it late still arrives in
#: time when a loaded machine delays the request by seconds.
LEASE_S = 3.0


@pytest.fixture(scope="module")
def srv(server_factory: Callable[..., LiveServer]) -> LiveServer:
    return server_factory("--lease-timeout", str(LEASE_S), env={"FORBAL_TOKEN": TOKEN})


def test_without_the_token_a_client_can_only_watch(srv: LiveServer) -> None:
    anon = srv.client(token=False)
    assert anon.get("/api/state").status_code == 200
    assert anon.get("/api/programs").status_code == 200
    assert anon.get("/api/control").json()["token_required"] is True
    with connect(srv.ws_url + "/ws/state?rate_hz=20") as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        assert json.loads(ws.recv(timeout=10))["type"] == "state"
    for path, body in (
        ("/api/control/acquire", {"client_name": "anon"}),
        ("/api/programs", {"name": "p", "space": "joint", "waypoints": [{"t_s": 0}]}),
        ("/api/jog", {"space": "joint", "axis": "q11", "step": 0.1}),
        ("/api/reset", {}),
    ):
        r = anon.post(path, json=body)
        assert r.status_code == 403, (path, r.text)
        err = error_of(r)
        assert err["type"] == "AccessDenied" and "operator token" in err["message"]
    wrong = srv.client(token=False, Authorization="Bearer not-the-token")
    assert wrong.post("/api/control/acquire", json={"client_name": "x"}).status_code == 403
    assert anon.get("/api/programs").json() == []  # nothing was stored


def test_estop_is_allowed_from_loopback_without_token_or_lease(srv: LiveServer) -> None:
    anon = srv.client(token=False)
    r = anon.post("/api/estop")
    assert r.status_code == 200 and r.json()["mode"] == "estop"
    assert srv.state()["mode"] == "estop"
    # Leaving e-stop is a command: it needs the lease.
    assert anon.post("/api/reset").status_code == 403
    op = srv.controller("resetter")
    assert op.post("/api/reset").json()["mode"] == "idle"
    op.post("/api/control/release")


@pytest.fixture
def fresh_long_lease(server_factory: Callable[..., LiveServer]) -> LiveServer:
    """A new server (nobody holds control) whose lease outlasts any request latency of a loaded
    machine: the contest below is about who holds control, not about expiry (tested with the
    short lease in test_lease_expires_without_renewal_and_commands_renew_it)."""
    return server_factory("--lease-timeout", "120", env={"FORBAL_TOKEN": TOKEN})


def test_two_clients_compete_for_control(fresh_long_lease: LiveServer) -> None:
    srv = fresh_long_lease
    a, b = srv.client(), srv.client()
    ra = a.post("/api/control/acquire", json={"client_name": "console-A"})
    assert ra.status_code == 200
    a.headers["X-Forbal-Lease"] = ra.json()["lease_id"]
    ctl = b.get("/api/control").json()
    assert ctl["held"] and ctl["holder"]["client_name"] == "console-A"
    assert "lease_id" not in json.dumps(ctl)
    # B is refused control, with the holder named.
    rb = b.post("/api/control/acquire", json={"client_name": "script-B"})
    assert rb.status_code == 403
    assert "console-A" in error_of(rb)["message"] and "takeover" in error_of(rb)["message"]
    # B is a viewer: commands are refused naming the holder, and nothing moves.
    q0 = srv.state()["q_goal"]
    r = b.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.2})
    assert r.status_code == 403
    assert "viewer" in error_of(r)["message"] and "console-A" in error_of(r)["message"]
    b.headers["X-Forbal-Lease"] = "forged-lease-id"
    assert (
        b.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.2}).status_code == 403
    )
    time.sleep(0.1)
    assert srv.state()["q_goal"] == q0
    # A commands.
    r = a.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.05})
    assert r.status_code == 200, r.text
    srv.wait_state(lambda s: s["mode"] == "idle")
    # Takeover: B holds it now, A's lease is void and A is told who took it.
    rb = b.post("/api/control/acquire", json={"client_name": "script-B", "takeover": True})
    assert rb.status_code == 200
    b.headers["X-Forbal-Lease"] = rb.json()["lease_id"]
    r = a.post("/api/jog", json={"space": "joint", "axis": "q11", "step": -0.05})
    assert r.status_code == 403 and "script-B" in error_of(r)["message"]
    assert b.post("/api/control/renew").status_code == 200
    assert b.post("/api/control/release").status_code == 204
    assert b.get("/api/control").json()["held"] is False
    r = b.post("/api/jog", json={"space": "joint", "axis": "q11", "step": -0.05})
    assert r.status_code == 403 and "nobody holds control" in error_of(r)["message"]


def test_lease_expires_without_renewal_and_commands_renew_it(srv: LiveServer) -> None:
    c = srv.client()  # a plain client: it renews only when told to
    r = c.post("/api/control/acquire", json={"client_name": "expiring", "takeover": True})
    c.headers["X-Forbal-Lease"] = r.json()["lease_id"]
    # Commands within the timeout keep it alive beyond one timeout.
    for _ in range(3):
        time.sleep(LEASE_S * 0.3)
        assert c.post("/api/control/renew").status_code == 200
    time.sleep(LEASE_S + 0.3)
    assert c.get("/api/control").json()["held"] is False
    r = c.post("/api/torque", json={"enabled": True})
    assert r.status_code == 403 and "expired" in error_of(r)["message"]
    # Once expired, anyone may take control without takeover.
    other = srv.client()
    assert other.post("/api/control/acquire", json={"client_name": "next"}).status_code == 200


@pytest.fixture(scope="module")
def long_lease(server_factory: Callable[..., LiveServer]) -> LiveServer:
    """A server whose lease outlasts any request latency of a loaded test machine."""
    return server_factory("--lease-timeout", "120", env={"FORBAL_TOKEN": TOKEN})


def test_reacquire_by_the_holder_keeps_its_lease(long_lease: LiveServer) -> None:
    srv = long_lease
    c = srv.client()
    first = c.post("/api/control/acquire", json={"client_name": "console", "takeover": True})
    lease = first.json()["lease_id"]
    again = c.post(
        "/api/control/acquire", json={"client_name": "console"}, headers={"X-Forbal-Lease": lease}
    )
    assert again.status_code == 200 and again.json()["lease_id"] == lease
    r = c.post("/api/control/acquire", json={"client_name": "\x00\x07 "})
    assert r.status_code == 422 and error_of(r)["where"] == "client_name"


def test_the_holders_name_does_not_give_its_lease(long_lease: LiveServer) -> None:
    srv = long_lease
    holder = srv.client()
    r = holder.post("/api/control/acquire", json={"client_name": "console", "takeover": True})
    lease = r.json()["lease_id"]
    holder.headers["X-Forbal-Lease"] = lease
    # Everyone sees the holder's name and address; giving them (same host, same token, even a
    # stale or forged lease id) is not holding the lease.
    assert srv.client().get("/api/control").json()["holder"]["client_name"] == "console"
    for headers in ({}, {"X-Forbal-Lease": "forged"}):
        copycat = srv.client(**headers)
        r = copycat.post("/api/control/acquire", json={"client_name": "console"})
        assert r.status_code == 403, r.text
        assert lease not in r.text
        err = error_of(r)
        assert "console" in err["message"] and "lease id" in err["message"]
    assert holder.post("/api/control/renew").json()["lease_id"] == lease  # still the holder's
    # With takeover the copycat is a new client with a new lease; the holder's id is void.
    copycat = srv.client()
    r = copycat.post("/api/control/acquire", json={"client_name": "console", "takeover": True})
    assert r.status_code == 200 and r.json()["lease_id"] != lease
    r = holder.post("/api/torque", json={"enabled": True})
    assert r.status_code == 403 and "viewer" in error_of(r)["message"]
    copycat.headers["X-Forbal-Lease"] = r.request.headers["X-Forbal-Lease"]  # (the old, void id)
    assert copycat.post("/api/control/renew").status_code == 403


def test_token_header_forms(srv: LiveServer) -> None:
    for headers in ({"X-Forbal-Token": TOKEN}, {"Authorization": f"bearer {TOKEN}"}):
        r = httpx.post(
            srv.base_url + "/api/control/acquire",
            json={"client_name": "hdr", "takeover": True},
            headers=headers,
        )
        assert r.status_code == 200, r.text
