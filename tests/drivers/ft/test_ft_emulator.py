"""The emulated sensor byte for byte, through a real pty and a plain pyserial port."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
import serial

from forbal_core.drivers.ft import tables as tb
from forbal_core.drivers.ft.emulator import FtEmulator
from forbal_core.drivers.ft.emulator_core import ZERO_OFFSET
from forbal_core.drivers.ft.protocol import (
    PacketReader,
    decode_ft,
    decode_string,
    encode_command,
    valid,
)
from forbal_core.errors import DriverError

LOAD = (1.0, -2.0, -30.0, 0.25, -0.5, 0.05)


@pytest.fixture
def emu() -> Iterator[FtEmulator]:
    with FtEmulator(lambda: np.array(LOAD), baud=115_200) as e:
        yield e


@pytest.fixture
def port(emu: FtEmulator) -> Iterator[serial.Serial]:
    with serial.Serial(emu.port_path, 115_200, timeout=0.5) as s:
        yield s


def _ask(port: serial.Serial, *cmd: int, wait_s: float = 0.3) -> bytes:
    port.reset_input_buffer()
    port.write(encode_command(*cmd))
    return port.read(tb.RESPONSE_SIZE) if wait_s else b""


def test_identify_replies_are_19_bytes_with_the_id(port: serial.Serial) -> None:
    for cid, text in ((1, "RFT40-SA01"), (2, "EMU00000001"), (3, "EMU-1.0")):
        reply = _ask(port, cid)
        assert len(reply) == 19 and valid(reply) and reply[1] == cid
        assert decode_string(reply) == text


def test_settings_round_trip_and_refusals(port: serial.Serial) -> None:
    assert _ask(port, tb.CMD_READ_RATE)[2] == 0  # factory 200 Hz
    assert _ask(port, tb.CMD_SET_RATE, 4)[2:4] == b"\x01\x00"  # 100 Hz
    assert _ask(port, tb.CMD_READ_RATE)[2] == 4
    # 500 Hz: beyond both the RFT40's 200 Hz and what 115200 baud carries -> error 2
    assert _ask(port, tb.CMD_SET_RATE, 7)[2:4] == b"\x00\x02"
    assert _ask(port, tb.CMD_SET_RATE, 9)[2:4] == b"\x00\x02"
    assert _ask(port, tb.CMD_SET_FILTER, 1, 6)[2:4] == b"\x01\x00"  # 50 Hz
    assert _ask(port, tb.CMD_READ_FILTER)[2:4] == b"\x01\x06"
    assert _ask(port, tb.CMD_SET_FILTER, 1, 15)[2:4] == b"\x00\x02"
    assert _ask(port, tb.CMD_SET_BAUD, 1)[2] == 1
    assert _ask(port, tb.CMD_READ_BAUD)[2:4] == b"\x00\x01"  # 921600 after the next reboot
    assert _ask(port, 0x04)[2:4] == b"\x00\x01"  # CAN-only command: unsupported


def test_read_once_decodes_to_the_load_plus_the_zero_offset(port: serial.Serial) -> None:
    reply = _ask(port, tb.CMD_READ_FT)
    wrench, bits = decode_ft(reply, tb.MODELS["RFT40-SA01"].dividers)
    np.testing.assert_allclose(wrench, np.add(LOAD, ZERO_OFFSET), atol=0.5 / 50)
    assert bits == 0


def test_stop_and_bias_get_no_reply_and_bad_commands_are_ignored(
    emu: FtEmulator, port: serial.Serial
) -> None:
    port.reset_input_buffer()
    port.write(encode_command(tb.CMD_STOP) + encode_command(tb.CMD_SET_BIAS, 1))
    bad = bytearray(encode_command(tb.CMD_READ_MODEL))
    bad[-2] ^= 0xFF
    port.write(bytes(bad) + b"\x13\x37")
    time.sleep(0.3)
    assert port.in_waiting == 0
    assert emu.stats()["bad_commands"] >= 1
    assert len(_ask(port, tb.CMD_READ_MODEL)) == 19  # resynchronised after the garbage


def test_streams_unrequested_at_the_set_rate_and_only_stop_and_bias_work(
    emu: FtEmulator, port: serial.Serial
) -> None:
    port.write(encode_command(tb.CMD_START))
    reader = PacketReader()
    t0 = time.monotonic()
    got: list[bytes] = []
    while time.monotonic() - t0 < 1.0:
        got += reader.feed(port.read(port.in_waiting or 1))
    assert all(p[1] == tb.CMD_START for p in got)
    skipped = emu.stats()["skipped"]  # an emulator starved of CPU skips what is > 50 ms late
    assert 120 <= len(got) + skipped <= 260  # 200 Hz for about one second
    seq = [p[15] << 8 | p[16] for p in got]
    assert bool(np.all(np.diff(seq) > 0))
    assert seq[-1] - seq[0] + 1 - len(seq) <= skipped  # none lost on the pty
    port.write(encode_command(tb.CMD_READ_MODEL))  # not executable while streaming: ignored
    port.write(encode_command(tb.CMD_SET_BIAS, 1))  # executable: the output becomes zero
    time.sleep(0.2)
    tail = reader.feed(port.read(port.in_waiting))
    assert tail and all(p[1] == tb.CMD_START for p in tail)
    zeroed, _ = decode_ft(tail[-1], tb.MODELS["RFT40-SA01"].dividers)
    np.testing.assert_allclose(zeroed, 0.0, atol=1e-9)
    port.write(encode_command(tb.CMD_STOP))
    time.sleep(0.1)
    port.reset_input_buffer()
    time.sleep(0.1)
    assert port.in_waiting == 0  # stopped, without a reply
    assert emu.stats()["ignored"] == 1


def test_byte_timing_paces_replies() -> None:
    # 57600 baud: an 11-byte command and a 19-byte reply take 5.2 ms on the line.
    with (
        FtEmulator(baud=57_600) as e,
        serial.Serial(e.port_path, 57_600, timeout=0.5) as s,
    ):
        times = []
        for _ in range(5):
            t = time.monotonic()
            s.write(encode_command(tb.CMD_READ_MODEL))
            assert len(s.read(19)) == 19
            times.append(time.monotonic() - t)
        assert min(times) >= tb.packet_wire_s(57_600, 30)


def test_refuses_bad_settings() -> None:
    with pytest.raises(DriverError, match="unknown"):
        FtEmulator(model="RFT99")
    with pytest.raises(DriverError, match="not an RFT line rate"):
        FtEmulator(baud=9600)
    with pytest.raises(DriverError, match="1000"):
        FtEmulator(rate_hz=1000)  # an RFT40 at 115200


def test_unplug_removes_the_link(tmp_path: object) -> None:
    from pathlib import Path

    link = Path(str(tmp_path)) / "ft"
    with FtEmulator(link_path=link, faults="unplug@0.3") as e:
        assert link.is_symlink()
        deadline = time.monotonic() + 10
        while e.running and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not e.running and not link.exists()
        assert any("unplug" in ev for ev in e.events)
