"""Host allow-list, Origin check and proxy headers through real servers: DNS rebinding (a foreign
Host, even with a matching Origin) gets 421, cross-site posts (JSON, simple form posts,
multipart uploads, e-stop) get 403 and change nothing, scripts without Origin still work, the
websocket handshake is checked the same way, and X-Forwarded-For counts only from a configured
proxy."""

from __future__ import annotations

import base64
import json
import os
import re
import socket
from collections.abc import Callable

import pytest
from websockets.sync.client import connect

from backend.http_guard import HostAllowList, split_host
from tests.backend.conftest import LiveServer, error_of, snapshot_of_store

pytestmark = pytest.mark.timeout(120)

EVIL = "http://evil.example"
TOKEN = "guard-operator-token"
CSV = b"t_s,x_m,z_m\n0,0.0,0.25\n1,0.02,0.25\n"


def _port(srv: LiveServer) -> int:
    return int(srv.base_url.rsplit(":", 1)[1])


def test_host_names_and_patterns() -> None:
    assert split_host("[::1]:8000") == ("::1", 8000)
    assert split_host("Robot.Lab.:80") == ("robot.lab", 80)
    assert split_host("localhost") == ("localhost", None)
    hosts = HostAllowList("0.0.0.0", ["robot.lab", "*.arm.example", "10.0.0.7"], machine_name="pc")
    for ok in ("localhost", "a.localhost", "127.0.0.5", "::1", "pc", "robot.lab", "x.arm.example"):
        assert hosts.allows(ok), ok
    assert hosts.allows("10.0.0.7") and hosts.allows("192.168.1.9", local_address="192.168.1.9")
    for bad in ("evil.example", "arm.example.evil.example", "0.0.0.0", "192.168.1.9", "", "pc2"):
        assert not hosts.allows(bad), bad


def test_dns_rebinding_host_is_refused_with_421(live_server: LiveServer) -> None:
    before = live_server.state()
    # The rebinding page: its own name as Host, and (same-origin for the browser) its Origin.
    evil = live_server.client(Host="evil.example", Origin=EVIL)
    for method, path, body in (
        ("POST", "/api/control/acquire", {"client_name": "evil"}),
        ("POST", "/api/reset", {}),
        ("POST", "/api/estop", None),
        ("GET", "/api/state", None),  # reading is refused too: the page must learn nothing
    ):
        r = evil.request(method, path, json=body)
        assert r.status_code == 421, (path, r.text)
        err = error_of(r)
        assert err["type"] == "MisdirectedRequest" and err["where"] == "Host"
        assert "evil.example" in err["message"] and "allowed_hosts" in err["message"]
        assert "localhost" in err["allowed"]
    assert live_server.client().get("/api/control").json()["held"] is False
    assert live_server.state()["mode"] == before["mode"]
    # The names a local client really uses are fine, with or without the port.
    port = _port(live_server)
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", "localhost", f"[::1]:{port}"):
        r = live_server.client(Host=host).get("/api/health")
        assert r.status_code == 200, (host, r.text)


def _handshake(srv: LiveServer, headers: dict[str, str]) -> tuple[int, bytes]:
    """A websocket upgrade request on a raw socket (to set Host freely): status and body."""
    key = base64.b64encode(os.urandom(16)).decode()
    head = {"Host": f"127.0.0.1:{_port(srv)}"} | headers
    lines = "".join(f"{k}: {v}\r\n" for k, v in head.items())
    with socket.create_connection(("127.0.0.1", _port(srv)), timeout=10) as sock:
        sock.sendall(
            f"GET /ws/state?rate_hz=10 HTTP/1.1\r\n{lines}Upgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = sock.recv(4096)
            assert chunk, data
            data += chunk
        status = int(data.split(b" ", 2)[1])
        if status == 101:
            return status, b""
        top, body = data.split(b"\r\n\r\n", 1)
        length = int(re.search(rb"content-length: *(\d+)", top.lower()).group(1))  # type: ignore[union-attr]
        while len(body) < length:
            body += sock.recv(4096)
        return status, body


def test_websocket_handshake_checks_host_and_origin(live_server: LiveServer) -> None:
    for headers, status in (({"Host": "evil.example"}, 421), ({"Origin": EVIL}, 403)):
        code, body = _handshake(live_server, headers)
        assert code == status
        assert json.loads(body)["error"]["where"] == next(iter(headers))
    own = f"http://127.0.0.1:{_port(live_server)}"
    assert _handshake(live_server, {"Origin": own})[0] == 101
    with connect(live_server.ws_url + "/ws/state?rate_hz=10") as ws:  # a script: no Origin
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"


def test_cross_site_requests_are_refused_and_change_nothing(live_server: LiveServer) -> None:
    plain = live_server.client()
    store_before = snapshot_of_store(plain)
    mode = live_server.state()["mode"]
    evil = live_server.client(Origin=EVIL)
    attempts = [
        evil.post("/api/estop"),  # the e-stop exemption is for people at the PC, not pages
        evil.post("/api/control/acquire", json={"client_name": "page"}),
        # simple requests (no pre-flight): a form post and text/plain
        evil.post("/api/estop", data={"x": "1"}),
        evil.post(
            "/api/programs",
            content=b'{"name": "p", "space": "joint", "waypoints": [{"t_s": 0}]}',
            headers={"content-type": "text/plain"},
        ),
        # a multipart upload from a foreign form
        evil.post("/api/programs/upload", files={"file": ("evil.csv", CSV, "text/csv")}),
        live_server.client(Origin="null").post("/api/estop"),
        live_server.client(**{"Sec-Fetch-Site": "cross-site"}).post("/api/estop"),
        live_server.client(Referer=EVIL + "/page.html").post("/api/estop"),
        evil.delete("/api/programs/1"),
    ]
    for r in attempts:
        assert r.status_code == 403, (r.request.url, r.text)
        err = error_of(r)
        assert err["type"] == "AccessDenied" and "cross-site" in err["message"]
        assert err["where"] in ("Origin", "Sec-Fetch-Site", "Referer")
    assert live_server.state()["mode"] == mode
    assert snapshot_of_store(plain) == store_before
    assert plain.get("/api/control").json()["held"] is False


def test_same_origin_and_scripts_without_origin_work(live_server: LiveServer) -> None:
    port = _port(live_server)
    for headers in (
        {},  # a script
        {"Origin": f"http://127.0.0.1:{port}"},  # /docs of the server itself
        {"Origin": f"http://localhost:{port}", "Host": f"localhost:{port}"},
        {"Sec-Fetch-Site": "same-origin"},
    ):
        c = live_server.client(**headers)
        r = c.post("/api/control/acquire", json={"client_name": "same", "takeover": True})
        assert r.status_code == 200, (headers, r.text)
        c.headers["X-Forbal-Lease"] = r.json()["lease_id"]
        assert c.post("/api/control/release").status_code == 204
    # a page of the same host on another port is another origin
    other = live_server.client(Origin=f"http://127.0.0.1:{port + 1}")
    assert other.post("/api/control/acquire", json={"client_name": "x"}).status_code == 403


def test_forwarded_for_is_ignored_by_default(live_server: LiveServer) -> None:
    c = live_server.client(**{"X-Forwarded-For": "203.0.113.9"})
    r = c.post("/api/control/acquire", json={"client_name": "fwd", "takeover": True})
    assert r.status_code == 200
    holder = c.get("/api/control").json()["holder"]
    assert holder["client_host"] == "127.0.0.1"
    c.headers["X-Forbal-Lease"] = r.json()["lease_id"]
    c.post("/api/control/release")


@pytest.fixture(scope="module")
def configured(server_factory: Callable[..., LiveServer]) -> LiveServer:
    return server_factory(
        "--allowed-host",
        "robot.lab",
        "--allowed-origin",
        "https://console.lab.example",
        "--trusted-proxy",
        "127.0.0.1",
        env={"FORBAL_TOKEN": TOKEN, "FORBAL_ALLOWED_HOSTS": "*.arm.example"},
    )


def test_configured_hosts_origins_and_proxy(configured: LiveServer) -> None:
    for host in ("robot.lab", "robot.lab:443"):
        assert configured.client(Host=host).get("/api/health").status_code == 200, host
    assert configured.client(Host="evil.example").get("/api/health").status_code == 421
    settings = configured.client().get("/api/health").json()["settings"]
    assert settings["allowed_hosts"] == ["robot.lab"]  # the option wins over the variable
    assert settings["trusted_proxies"] == ["127.0.0.1"]
    # the configured console origin may command (with the token), others may not
    page = configured.client(Host="robot.lab", Origin="https://console.lab.example")
    r = page.post("/api/control/acquire", json={"client_name": "lab console"})
    assert r.status_code == 200, r.text
    # behind the trusted proxy, the client's address is the forwarded one ...
    holder = configured.client().get("/api/control").json()["holder"]
    assert holder["client_host"] == "127.0.0.1"
    via_proxy = configured.client(**{"X-Forwarded-For": "203.0.113.9"})
    r = via_proxy.post("/api/control/acquire", json={"client_name": "remote", "takeover": True})
    assert r.status_code == 200
    assert configured.client().get("/api/control").json()["holder"]["client_host"] == (
        "203.0.113.9"
    )
    # ... so a remote client forwarded by the proxy is not "at the robot's PC": its e-stop
    # needs the token, while a local one without the token may still stop the arm
    anon_remote = configured.client(token=False, **{"X-Forwarded-For": "203.0.113.9"})
    r = anon_remote.post("/api/estop")
    assert r.status_code == 403 and error_of(r)["where"] == "Authorization"
    assert configured.client(token=False).post("/api/estop").status_code == 200


def test_bad_guard_settings_are_refused() -> None:
    from backend.config import Settings, SettingsError

    for env in (
        {"FORBAL_ALLOWED_HOSTS": "evil.example:80"},
        {"FORBAL_ALLOWED_ORIGINS": "console.lab"},
        {"FORBAL_TRUSTED_PROXIES": "proxy.lab"},
    ):
        with pytest.raises(SettingsError) as info:
            Settings.load(env)
        assert next(iter(env)) in str(info.value)
    s = Settings.load({"FORBAL_ALLOWED_HOSTS": "A.lab, 10.0.0.1 ,*.b.lab"})
    assert s.allowed_hosts == ("a.lab", "10.0.0.1", "*.b.lab")
