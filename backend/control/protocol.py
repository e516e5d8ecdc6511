"""The command protocol between the web process and the control process.

A request is ``(request_id, command, kwargs)``; the reply ``(request_id, ok, value)`` where
``value`` is the command's result, or, when ``ok`` is False, an :class:`ErrorReply` from which
the web process rebuilds the very exception the controller raised (type, message, ``value``,
``allowed``, ``where`` and any other attribute such as ``servo_id``), so the HTTP layer maps it
exactly as it would an in-process call. Both ends speak over a
:class:`multiprocessing.connection.Connection` (pickle, authenticated with a key).

:data:`COMMANDS` is the whole surface: the control process answers nothing else.
"""

from __future__ import annotations

import hashlib
import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from forbal_core.errors import ForbalError

#: Commands the control process answers (``ControlServer._handle``).
COMMANDS = frozenset(
    {
        "hello",
        "jog",
        "move_to",
        "start_run",
        "pause_run",
        "resume_run",
        "stop_run",
        "set_freedrive",
        "set_torque",
        "estop",
        "reset",
        "set_counter_masses",
        "driver_info",
        "recorder_stats",
        "ft_info",
        "ft_bias",
        "ft_calibrate",
        "ft_reset_calibration",
        "ft_reconnect",
        "shutdown",
    }
)


class ControlProcessError(ForbalError):
    """The control process is not running, does not answer, or broke the protocol."""


@dataclass(frozen=True)
class ErrorReply:
    """An exception raised in the control process, ready to be raised again in the web one.

    Attributes:
        module: Module of the exception class.
        name: Qualified class name.
        message: ``str(exc)``.
        attrs: The exception's attributes (``value``, ``allowed``, ``where``, ...).
    """

    module: str
    name: str
    message: str
    attrs: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, exc: BaseException) -> ErrorReply:
        """Describe ``exc`` (attributes that do not pickle are left out)."""
        import pickle

        attrs: dict[str, Any] = {}
        for k, v in vars(exc).items():
            try:
                pickle.dumps(v)
            except Exception:  # anything unpicklable stays behind
                continue
            attrs[k] = v
        t = type(exc)
        return cls(t.__module__, t.__qualname__, str(exc), attrs)

    def exception(self) -> BaseException:
        """The exception again: same class when it is importable, else a ForbalError."""
        try:
            cls: Any = importlib.import_module(self.module)
            for part in self.name.split("."):
                cls = getattr(cls, part)
            if not (isinstance(cls, type) and issubclass(cls, BaseException)):
                raise TypeError(self.name)
            exc = cls.__new__(cls)
            BaseException.__init__(exc, self.message)
            exc.__dict__.update(self.attrs)
            return exc
        except (ImportError, AttributeError, TypeError):
            return ControlProcessError(
                f"control process: {self.name}: {self.message}", where="control"
            )


def control_address(data_dir: Path) -> str:
    """The control process's listening address for a data directory: a Linux abstract unix
    socket (no file to go stale, no path-length limit), one per data directory."""
    digest = hashlib.sha1(str(Path(data_dir).resolve()).encode()).hexdigest()[:20]
    return f"\0forbal-control-{digest}"


def key_path(data_dir: Path) -> Path:
    """The file holding the control process's authentication key (mode 0600)."""
    return Path(data_dir) / "control.key"
