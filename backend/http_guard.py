"""Browser-facing request checks (ASGI middleware): the ``Host`` allow-list and the ``Origin``
check, for HTTP and for the websocket handshake.

Threat model (``docs/api.md``, section Security). The server owns a robot arm; the attacker of
interest is a **web page** in the operator's browser (or any browser on the network), which can
make that browser send requests to the server but cannot read the operator token or a lease id:

* **DNS rebinding**: a page on ``evil.example`` re-points its own name at ``127.0.0.1``; the
  browser then treats the robot's API as same-origin with the page. Such requests carry
  ``Host: evil.example``. :class:`HttpGuard` answers every request whose ``Host`` is not a name
  of this server with **421** (:class:`MisdirectedRequest`, nothing runs). Names of this server
  (:class:`HostAllowList`): ``localhost`` and ``*.localhost``, loopback addresses, the bind host,
  the address the connection arrived on, this machine's host name, and the ``allowed_hosts``
  setting (names, ``*.domain`` patterns or addresses). A request without ``Host`` (HTTP/1.0, no
  browser) is let through.
* **Cross-site requests** (CSRF): a page on another origin can send "simple" requests with no
  pre-flight -- a form post (``application/x-www-form-urlencoded``, ``multipart/form-data``,
  ``text/plain``), which reach the handler. Every request that can change something (any
  method but ``GET``, ``HEAD``, ``OPTIONS``; e-stop included: a foreign page must not be able to
  stop a run either) and every websocket handshake is checked: with an ``Origin`` header it must
  be this server's own origin (its host and port equal the ``Host`` header) or listed in
  ``allowed_origins``; ``Origin: null`` (sandboxed frames, file pages) is foreign. Refused: **403**
  :class:`~backend.errors.AccessDenied` with ``where = "Origin"``.
* **Non-browser clients** (scripts, the console's backend client, curl) send no ``Origin``. They
  are not a cross-site threat (whoever runs them could send any header anyway), so a request
  without ``Origin`` is accepted -- and still needs the token and lease like any other. Browsers
  always send ``Origin`` on cross-origin posts; for the rare browser request without one, a
  ``Sec-Fetch-Site: cross-site|same-site`` header or a foreign ``Referer`` is refused the same way.

The checks run before routing and before the body is read, cost a few string operations, and
never touch the controller.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Iterable
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from backend.config import Settings
from backend.errors import AccessDenied, error_body
from forbal_core.errors import ForbalError

#: Methods that cannot change anything (everything else is checked for its Origin).
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: Default port of each scheme (an Origin omits it).
DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


class MisdirectedRequest(ForbalError):  # noqa: N818 (named after the HTTP status)
    """The request's ``Host`` is not a name of this server (DNS rebinding protection). 421."""


def split_host(host: str) -> tuple[str, int | None]:
    """``(name, port)`` of a ``Host`` header or URL authority (lower case, no trailing dot;
    IPv6 without brackets; port None if absent or not a number)."""
    host = host.strip().lower()
    name, port_text = host, ""
    if host.startswith("["):
        end = host.find("]")
        name, rest = (host[1:end], host[end + 1 :]) if end > 0 else (host, "")
        port_text = rest.removeprefix(":")
    elif host.count(":") == 1:
        name, port_text = host.split(":")
    port = int(port_text) if port_text.isdigit() else None
    return name.rstrip("."), port


def _ip(name: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(name)
    except ValueError:
        return None


class HostAllowList:
    """The names this server answers to.

    Args:
        bind_host: The address the server listens on (``0.0.0.0`` / ``::`` add nothing).
        extra: More names, ``*.domain`` patterns or addresses (the ``allowed_hosts`` setting).
        machine_name: This machine's host name (default: ``socket.gethostname()``).
    """

    def __init__(
        self, bind_host: str, extra: Iterable[str] = (), *, machine_name: str | None = None
    ) -> None:
        names = {"localhost"}
        machine = (machine_name if machine_name is not None else socket.gethostname()).lower()
        if machine:
            names.add(machine.rstrip("."))
        bind, _ = split_host(bind_host)
        bind_ip = _ip(bind)
        if bind_ip is None:
            names.add(bind)
        elif not bind_ip.is_unspecified:
            names.add(str(bind_ip))
        self.suffixes = tuple(e[1:] for e in extra if e.startswith("*."))  # ".domain"
        for e in extra:
            if not e.startswith("*."):
                ip = _ip(e)
                names.add(str(ip) if ip is not None else e)
        self.names = frozenset(names)

    def allows(self, name: str, *, local_address: str | None = None) -> bool:
        """True if ``name`` (a Host's name part, from :func:`split_host`) names this server.

        Args:
            name: The host name or address.
            local_address: The address the connection arrived on (always a name of it).
        """
        if name in self.names or name.endswith(".localhost") or name.endswith(self.suffixes):
            return bool(name)
        ip = _ip(name)
        if ip is None:
            return False
        if ip.is_loopback or str(ip) in self.names:
            return True
        local = _ip(local_address.strip("[]")) if local_address else None
        return local is not None and (local == ip or local == _mapped(ip) or ip == _mapped(local))

    def describe(self) -> list[str]:
        """The allowed names for error messages."""
        patterns = [f"*{suffix}" for suffix in self.suffixes]
        return [*sorted(self.names), *patterns, "*.localhost", "loopback addresses"]


def _mapped(
    ip: ipaddress.IPv4Address | ipaddress.IPv6Address,
) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    """The IPv4 address of an IPv4-mapped IPv6 address (``::ffff:1.2.3.4``), else None."""
    return ip.ipv4_mapped if isinstance(ip, ipaddress.IPv6Address) else None


class HttpGuard:
    """ASGI middleware: refuse foreign ``Host`` (421) and foreign ``Origin`` (403) before the app.

    Args:
        app: The application.
        settings: ``host``, ``allowed_hosts`` and ``allowed_origins`` are used.
        machine_name: Override of this machine's host name (tests).
    """

    def __init__(self, app: ASGIApp, settings: Settings, *, machine_name: str | None = None):
        self.app = app
        self.hosts = HostAllowList(settings.host, settings.allowed_hosts, machine_name=machine_name)
        self.origins = frozenset(settings.allowed_origins)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        error = self.check(scope, headers)
        if error is None:
            await self.app(scope, receive, send)
        elif kind == "http":
            await _http_error(send, error)
        else:
            await _ws_refuse(scope, send, error)

    def check(self, scope: Scope, headers: dict[str, str]) -> ForbalError | None:
        """The error to answer ``scope`` with, or None if it may go on."""
        host = headers.get("host")
        if host is not None:
            name, _ = split_host(host)
            server = scope.get("server")
            if not self.hosts.allows(name, local_address=server[0] if server else None):
                return MisdirectedRequest(
                    f"Host {host!r} is not a name of this server: refused against DNS "
                    "rebinding; add the name to the allowed_hosts setting "
                    "(FORBAL_ALLOWED_HOSTS, --allowed-host) if clients really use it",
                    value=host[:200],
                    allowed=self.hosts.describe(),
                    where="Host",
                )
        if scope["type"] == "http" and scope["method"] in SAFE_METHODS:
            return None
        return self._check_origin(scope, headers, host)

    def _check_origin(
        self, scope: Scope, headers: dict[str, str], host: str | None
    ) -> ForbalError | None:
        origin = headers.get("origin")
        source = "Origin"
        if origin is None:
            site = headers.get("sec-fetch-site", "").lower()
            if site in ("cross-site", "same-site"):
                return self._foreign(f"Sec-Fetch-Site: {site}", "Sec-Fetch-Site")
            referer = headers.get("referer")
            if referer is None:
                return None  # not a browser (scripts, the console's backend client)
            parts = urlsplit(referer)
            origin, source = f"{parts.scheme}://{parts.netloc}", "Referer"
        if self._same_origin(origin, host, scope) or origin.lower().rstrip("/") in self.origins:
            return None
        return self._foreign(origin, source)

    @staticmethod
    def _same_origin(origin: str, host: str | None, scope: Scope) -> bool:
        parts = urlsplit(origin.strip().lower())
        if host is None or parts.scheme not in DEFAULT_PORTS or not parts.hostname:
            return False
        try:
            origin_port = parts.port or DEFAULT_PORTS[parts.scheme]
        except ValueError:
            return False
        host_name, host_port = split_host(host)
        own_scheme = str(scope.get("scheme", "http"))
        # behind a TLS proxy the page is https while the server speaks http: compare the
        # authority (host and port) only
        port = host_port or DEFAULT_PORTS.get(own_scheme, 80)
        return split_host(parts.netloc)[0] == host_name and origin_port == port

    def _foreign(self, origin: str, where: str) -> AccessDenied:
        return AccessDenied(
            f"cross-site request refused: {where} {origin!r} is not this server's origin; "
            "a browser page may command the arm only from the server's own origin or one in "
            "the allowed_origins setting (FORBAL_ALLOWED_ORIGINS, --allowed-origin)",
            value=origin[:200],
            allowed=sorted(self.origins) or None,
            where=where,
        )


def _status(exc: ForbalError) -> int:
    return 421 if isinstance(exc, MisdirectedRequest) else 403


async def _http_error(send: Send, exc: ForbalError) -> None:
    body = json.dumps(error_body(exc)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": _status(exc),
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


async def _ws_refuse(scope: Scope, send: Send, exc: ForbalError) -> None:
    """Refuse a websocket handshake with an HTTP answer carrying the error body (where the
    server supports the ASGI extension for it), else with a bare close (HTTP 403)."""
    if "websocket.http.response" in (scope.get("extensions") or {}):
        body = json.dumps(error_body(exc)).encode()
        await send(
            {
                "type": "websocket.http.response.start",
                "status": _status(exc),
                "headers": [(b"content-type", b"application/json")],
            }
        )
        await send({"type": "websocket.http.response.body", "body": body})
    else:
        await send({"type": "websocket.close", "code": 1008})
