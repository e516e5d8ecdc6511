"""``forbal emulate-ft``: the Robotous RFT force/torque sensor on a pseudo-terminal.

The options here are shared with ``forbal emulate --ft-link`` (prefixed ``--ft-``), which runs
the sensor from the same simulated arm as the servos.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from types import FrameType

import numpy as np

from forbal_core.drivers.ft import tables as tb
from forbal_core.drivers.ft.emulator import FtEmulator, constant_load
from forbal_core.drivers.ft.faults import FT_FAULT_ITEMS, FtFaultSpecError, parse_ft_faults
from forbal_core.errors import DriverError

_EPILOG = """\
fault spec (--faults SPEC): comma-separated items; T, D = emulator seconds, P = probability:
  unplug@T              the pty closes at T (USB unplug); the emulator then exits
  stall@T[+D]           from T (for D s, default for good) nothing is sent or answered
  noise=SF[/ST]         Gaussian noise, SF N on forces, ST N*m on torques (ST = SF/40)
  drift=RF[/RT]         every axis drifts RF N/s, RT N*m/s (RT = RF/40)
  overload=AXIS@T[+D]   AXIS (Fx Fy Fz Tx Ty Tz) beyond 120 % capacity from T (D = 0.5 s)
  crc=P                 an F/T packet gets a wrong checksum with probability P
  truncate=P            an F/T packet is cut short with probability P
  garbage=P             1..8 random bytes precede an F/T packet with probability P
  seed=N                seed of the random draws (default 0)
example: "noise=0.05,crc=0.01,truncate=0.01,overload=Fz@3,stall@5+0.5,unplug@20"
See docs/ft-sensor.md.
"""


def add_ft_options(parser: argparse.ArgumentParser, prefix: str = "") -> None:
    """The sensor's options (``--model``, ``--baud``, ``--rate``, ``--filter``, ``--faults``),
    with ``prefix`` (``"ft-"``) when they sit beside the bus emulator's."""
    p = f"--{prefix}"
    parser.add_argument(
        p + "model",
        default=tb.DEFAULT_MODEL,
        choices=sorted(tb.MODELS),
        metavar="MODEL",
        help=f"RFT model played (default {tb.DEFAULT_MODEL}); one of {', '.join(tb.MODELS)}",
    )
    parser.add_argument(
        p + "baud",
        type=int,
        default=115_200,
        help="line rate of the byte timing, one of "
        f"{', '.join(str(b) for b in sorted(tb.MAX_RATE_BY_BAUD))} (default 115200)",
    )
    parser.add_argument(
        p + "rate",
        type=float,
        default=200.0,
        help="output rate stored at start, Hz (default 200); one of "
        f"{', '.join(f'{r:g}' for r in sorted(set(tb.RATE_BY_INDEX.values())))}",
    )
    parser.add_argument(
        p + "filter",
        type=float,
        default=None,
        metavar="HZ",
        help="the sensor's own low-pass cutoff stored at start (default off)",
    )
    parser.add_argument(
        p + "faults", default=None, metavar="SPEC", help=f"comma-separated: {FT_FAULT_ITEMS}"
    )


def check_ft_options(args: argparse.Namespace, prefix: str = "") -> None:
    """Refuse a bad fault spec before anything starts (the rest is checked by the emulator).

    Raises:
        FtFaultSpecError: The spec does not parse.
    """
    attr = prefix.replace("-", "_")
    try:
        parse_ft_faults(getattr(args, attr + "faults"))
    except FtFaultSpecError as exc:
        raise FtFaultSpecError(
            f"--{prefix}faults: {exc.message}", value=exc.value, where=exc.where
        ) from None


def ft_emulator(
    args: argparse.Namespace, *, prefix: str = "", link: str, load: object = None
) -> FtEmulator:
    """The emulator the parsed options describe (not started)."""
    attr = prefix.replace("-", "_")
    return FtEmulator(
        load,  # type: ignore[arg-type]
        model=getattr(args, attr + "model"),
        link_path=link,
        baud=getattr(args, attr + "baud"),
        faults=getattr(args, attr + "faults"),
        rate_hz=getattr(args, attr + "rate"),
        cutoff_hz=getattr(args, attr + "filter"),
    )


def describe(emu: FtEmulator) -> str:
    """One line for the console: model, port, line and output rate, faults."""
    return (
        f"{emu.core.model.name} on {emu.port_path} -> {emu.slave_path}, {emu.baud} baud, "
        f"{emu.core.rate_hz:g} Hz" + (" (faults)" if emu.faults != parse_ft_faults(None) else "")
    )


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``emulate-ft`` subcommand."""
    parser = subparsers.add_parser(
        "emulate-ft",
        help="emulate the Robotous RFT force/torque sensor on a pty",
        description=(
            "Open a pseudo-terminal and answer on it as a Robotous RFT force/torque sensor\n"
            "(11-byte commands, 19-byte replies, streaming at the set rate with the line's\n"
            "byte timing). Point the F/T driver (forbal serve --ft-port) at --link. Runs\n"
            "until Ctrl-C or an unplug@T fault. For a sensor under a simulated arm use\n"
            "forbal emulate --ft-link. See docs/ft-sensor.md."
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--link", required=True, help="path of a symlink to the pty")
    add_ft_options(parser)
    parser.add_argument(
        "--load",
        default="0,0,0,0,0,0",
        metavar="FX,FY,FZ,TX,TY,TZ",
        help="constant wrench on the sensor, N and N*m (default none)",
    )
    parser.set_defaults(func=run)


def parse_load(text: str) -> np.ndarray:
    """``"0,0,-20,0,0.1,0"`` -> a wrench ``(6,)``.

    Raises:
        DriverError: Not six finite numbers.
    """
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6 or not np.all(np.isfinite(values)):
        raise DriverError(
            f"--load {text!r}: want six numbers FX,FY,FZ,TX,TY,TZ (N, N*m)",
            value=text,
            where="--load",
        )
    return np.asarray(values)


def serve(emulators: list[FtEmulator], *, extra_running: object = None) -> int:
    """Run started emulators in the foreground until Ctrl-C, SIGTERM or an unplug."""

    def _terminate(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _terminate)
    seen = [0] * len(emulators)
    try:
        while all(e.running for e in emulators):
            time.sleep(0.1)
            for k, emu in enumerate(emulators):
                for event in emu.events[seen[k] :]:
                    print(f"forbal emulate-ft: {event}", flush=True)
                seen[k] = len(emu.events)
    except KeyboardInterrupt:
        pass
    finally:
        for emu in emulators:
            emu.stop()
    errors = [e.error for e in emulators if e.error is not None]
    if errors:
        print(f"forbal emulate-ft: stopped by {errors[0]!r}", file=sys.stderr)
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the sensor emulator in the foreground."""
    check_ft_options(args)
    emu = ft_emulator(args, link=args.link, load=constant_load(parse_load(args.load)))
    emu.start()
    print(f"forbal emulate-ft: {describe(emu)}", flush=True)
    code = serve([emu])
    st = emu.stats()
    print(
        f"forbal emulate-ft: port closed after {st['ft_packets']} F/T packets "
        f"({st['skipped']} skipped by a late emulator)",
        flush=True,
    )
    return code
