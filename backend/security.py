"""Access rules: the operator token and the control lease.

* **Watching** (every ``GET`` and the ``/ws/state`` stream) is open to every client.
* **Operator token.** When a token is configured (``FORBAL_TOKEN`` / ``--token``; required to bind
  to a non-loopback host), every other request must carry it, as ``Authorization: Bearer <token>``
  or ``X-Forbal-Token: <token>``; without it the answer is 403 :class:`AccessDenied`. Without a
  configured token (loopback only) every local client is an operator.
* **Control lease.** Commands that move the arm or change its mode (jog, move, freedrive, torque,
  reset, counter masses, runs) also need the control lease: ``POST /api/control/acquire`` returns
  a lease id that the commands carry in ``X-Forbal-Lease``. One client holds it at a time; it
  expires ``lease_timeout_s`` after the last renewal (``POST /api/control/renew``, or any command
  the holder sends); ``takeover=true`` takes it from the holder; everyone else gets 403 naming the
  holder. Program and run-record edits need the token, not the lease.
* **Client identity.** A client *is* the lease id it holds: a secret (192 random bits) that only
  the acquire answer carries and ``GET /api/control`` never shows. Name and address are labels
  for people (shown to every viewer, and one token is shared by every operator), so they prove
  nothing: an ``acquire`` with the holder's name but without its lease id is another client's,
  refused like any other (or, with ``takeover``, given a *new* id). The holder re-acquiring with
  its lease id in ``X-Forbal-Lease`` gets the same lease renewed. The lease is not tied to the
  address either (a console behind NAT or a proxy may change it; the secret is what counts).
* **E-stop** needs no lease: any client with the token may stop the arm, and so may any client
  connecting from the loopback interface even without the token (safety first: whoever stands at
  the robot's PC can always stop it).
"""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, datetime

from fastapi import Request

from backend.config import Settings, is_loopback
from backend.errors import AccessDenied
from forbal_core.errors import LimitError

LEASE_HEADER = "X-Forbal-Lease"
TOKEN_HEADER = "X-Forbal-Token"
#: Longest client name kept, characters.
CLIENT_NAME_MAX_LEN = 64


@dataclass(frozen=True)
class Lease:
    """One control lease.

    Attributes:
        id: The secret the holder sends in ``X-Forbal-Lease``.
        client_name: Name the client gave (sanitised).
        client_host: Address the lease was acquired from.
        acquired_at: UTC ISO-8601 time of acquisition.
        expires_at: Monotonic time at which it expires unless renewed, s.
    """

    id: str
    client_name: str
    client_host: str
    acquired_at: str
    expires_at: float


def clean_client_name(name: str) -> str:
    """Printable characters only, whitespace collapsed, at most 64 characters.

    Raises:
        LimitError: Nothing printable is left.
    """
    text = "".join(ch if ch.isprintable() else " " for ch in str(name))
    text = " ".join(text.split())[:CLIENT_NAME_MAX_LEN].rstrip()
    if not text:
        raise LimitError(
            f"client_name {name!r} is empty after removing control characters",
            value=name,
            allowed=f"1..{CLIENT_NAME_MAX_LEN} printable characters",
            where="client_name",
        )
    return text


class ControlLeases:
    """The one control lease of the server (thread-safe).

    Args:
        timeout_s: A lease expires this long after acquisition or its last renewal, s.
        clock: Monotonic clock (injectable for tests).
    """

    def __init__(self, timeout_s: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._lease: Lease | None = None

    def _current(self) -> Lease | None:
        lease = self._lease
        if lease is not None and lease.expires_at <= self._clock():
            self._lease = lease = None
        return lease

    def holder(self) -> Lease | None:
        """The unexpired lease, if any."""
        with self._lock:
            return self._current()

    def expires_in_s(self, lease: Lease) -> float:
        """Seconds until ``lease`` expires (<= 0 once expired)."""
        return lease.expires_at - self._clock()

    def describe(self, lease: Lease) -> str:
        """``'name' from host (expires in N s)`` for messages."""
        return (
            f"{lease.client_name!r} from {lease.client_host} "
            f"(lease expires in {max(0.0, self.expires_in_s(lease)):.1f} s)"
        )

    def acquire(
        self,
        client_name: str,
        client_host: str,
        *,
        takeover: bool = False,
        lease_id: str | None = None,
    ) -> Lease:
        """Take control.

        A client is identified by the lease id it holds, nothing else: the holder re-acquiring
        with its current ``lease_id`` gets it renewed (same id). Name and address are labels
        anyone can see and copy, so a client that merely gives the holder's name is another
        client: refused, or with ``takeover`` given a new lease (the holder's id becomes void).

        Raises:
            AccessDenied: Another client holds it and ``takeover`` is false.
            LimitError: Empty client name.
        """
        name = clean_client_name(client_name)
        with self._lock:
            held = self._current()
            now = self._clock()
            if held is not None and lease_id and hmac.compare_digest(held.id, lease_id):
                self._lease = replace(held, client_name=name, expires_at=now + self.timeout_s)
                return self._lease
            if held is not None and not takeover:
                raise AccessDenied(
                    f"control is held by {self.describe(held)}; ask for takeover=true to take it"
                    + (
                        f" (the holder proves itself with its lease id in {LEASE_HEADER}, not "
                        "by its name)"
                        if held.client_name == name
                        else ""
                    ),
                    value=name,
                    allowed=held.client_name,
                    where="control",
                )
            self._lease = Lease(
                id=secrets.token_urlsafe(24),
                client_name=name,
                client_host=client_host,
                acquired_at=datetime.now(UTC).isoformat(timespec="milliseconds"),
                expires_at=now + self.timeout_s,
            )
            return self._lease

    def check(self, lease_id: str | None, *, renew: bool = True) -> Lease:
        """The lease named by ``lease_id`` if it is the current one (renewed by default).

        Raises:
            AccessDenied: No lease id, nobody holds control, or another client does (named).
        """
        with self._lock:
            held = self._current()
            if held is not None and lease_id and hmac.compare_digest(held.id, lease_id):
                if renew:
                    self._lease = held = replace(held, expires_at=self._clock() + self.timeout_s)
                return held
        if held is None:
            why = (
                "the lease has expired or was released"
                if lease_id
                else f"send the lease id in the {LEASE_HEADER} header"
            )
            raise AccessDenied(
                f"this command needs the control lease: nobody holds control ({why}); "
                "POST /api/control/acquire first",
                value=None,
                where=LEASE_HEADER,
            )
        raise AccessDenied(
            f"this client is a viewer: control is held by {self.describe(held)}",
            value=None if not lease_id else "invalid or superseded lease",
            allowed=held.client_name,
            where=LEASE_HEADER,
        )

    def release(self, lease_id: str | None) -> None:
        """Give control back (the lease must be the current one).

        Raises:
            AccessDenied: As :meth:`check`.
        """
        self.check(lease_id, renew=False)
        with self._lock:
            self._lease = None


class Access:
    """Token and lease checks for requests (used by the route dependencies).

    Args:
        settings: Server settings (``token``, ``lease_timeout_s``).
        leases: The lease holder (created from the settings if omitted).
    """

    def __init__(self, settings: Settings, leases: ControlLeases | None = None) -> None:
        self.token = settings.token
        self.leases = leases or ControlLeases(settings.lease_timeout_s)

    @staticmethod
    def client_host(request: Request) -> str:
        """The peer address of a request (``unknown`` if the server does not know it)."""
        return request.client.host if request.client is not None else "unknown"

    def token_ok(self, request: Request) -> bool:
        """True if no token is configured or the request carries the right one."""
        if self.token is None:
            return True
        given = request.headers.get(TOKEN_HEADER)
        auth = request.headers.get("Authorization", "")
        if given is None and auth[:7].lower() == "bearer ":
            given = auth[7:].strip()
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def require_operator(self, request: Request) -> None:
        """Raise :class:`AccessDenied` unless the request may change something."""
        if not self.token_ok(request):
            raise AccessDenied(
                "this server needs the operator token for commands: send "
                f"'Authorization: Bearer <token>' or '{TOKEN_HEADER}: <token>' "
                "(without it a client can only watch: GET requests and /ws/state)",
                where="Authorization",
            )

    def require_control(self, request: Request) -> Lease:
        """Operator token and the current control lease (renewed); returns the lease."""
        self.require_operator(request)
        return self.leases.check(request.headers.get(LEASE_HEADER))

    def require_estop(self, request: Request) -> None:
        """E-stop: the token, or a loopback peer (no lease needed)."""
        if self.token_ok(request) or is_loopback(self.client_host(request)):
            return
        self.require_operator(request)
