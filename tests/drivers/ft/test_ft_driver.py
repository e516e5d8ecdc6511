"""RftSensor over the emulator's pty: identify, settings, streaming, bias, every fault typed."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from forbal_core.drivers.ft import (
    FtChecksumError,
    FtCommandError,
    FtOverloadError,
    FtPortGoneError,
    FtSilentError,
    RftSensor,
)
from forbal_core.drivers.ft import tables as tb
from forbal_core.drivers.ft.emulator import FtEmulator
from forbal_core.drivers.ft.emulator_core import ZERO_OFFSET
from forbal_core.errors import DriverError

LOAD = np.array([1.0, -2.0, -30.0, 0.25, -0.5, 0.05])
FAST = 921_600


def _until(cond: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)


@pytest.fixture
def pair() -> Iterator[tuple[FtEmulator, RftSensor]]:
    with FtEmulator(lambda: LOAD, baud=FAST) as emu:
        sensor = RftSensor(emu.port_path, baud=FAST)
        sensor.connect()
        yield emu, sensor
        sensor.close()


def _open(faults: str, **kw: object) -> tuple[FtEmulator, RftSensor]:
    emu = FtEmulator(lambda: LOAD, baud=FAST, faults=faults, **kw).start()  # type: ignore[arg-type]
    sensor = RftSensor(emu.port_path, baud=FAST, silent_ms=150.0)
    sensor.connect()
    return emu, sensor


def test_connect_identifies_and_picks_the_dividers(pair: tuple[FtEmulator, RftSensor]) -> None:
    _, s = pair
    assert s.info is not None
    assert (s.info.model, s.info.serial) == ("RFT40-SA01", "EMU00000001")
    assert s.info.firmware == "EMU-1.0"
    assert s.info.dividers == (50, 50, 50, 2000, 2000, 2000) and s.info.known_model
    assert s.rate_hz == 200.0


def test_other_models_decode_with_their_own_dividers() -> None:
    with (
        FtEmulator(lambda: LOAD, model="RFT80-6A03", baud=FAST) as emu,
        RftSensor(emu.port_path, baud=FAST) as s,
    ):
        assert s.info is not None and s.info.dividers == (25, 25, 25, 500, 500, 500)
        got = s.read_once().wrench
        np.testing.assert_allclose(got, LOAD + ZERO_OFFSET, atol=0.5 / 25)


def test_settings_round_trip(pair: tuple[FtEmulator, RftSensor]) -> None:
    _, s = pair
    assert s.read_filter() is None
    s.set_filter(50.0)
    assert s.read_filter() == 50.0
    s.set_filter(None)
    assert s.read_filter() is None
    s.set_rate(100.0)
    assert s.read_rate() == 100.0
    s.set_baud(460_800)
    assert s.read_baud() == (FAST, 460_800)
    assert s.overload_counts() == dict.fromkeys(tb.AXES, 0)


def test_bad_settings_are_refused_before_sending(pair: tuple[FtEmulator, RftSensor]) -> None:
    emu, s = pair
    before = emu.stats()["commands"]
    with pytest.raises(DriverError, match="above 200 Hz"):
        s.set_rate(500.0)  # an RFT40 tops out at 200 Hz
    with pytest.raises(DriverError, match="not an RFT rate"):
        s.set_rate(250.0)
    with pytest.raises(DriverError, match="not an RFT cutoff"):
        s.set_filter(60.0)
    with pytest.raises(DriverError, match="not an RFT line rate"):
        s.set_baud(9600)
    assert emu.stats()["commands"] == before


def test_stream_is_timestamped_contiguous_and_exact(pair: tuple[FtEmulator, RftSensor]) -> None:
    _, s = pair
    s.start()
    _until(lambda: s.packets >= 60)
    with pytest.raises(FtCommandError, match="only Stop and Set Bias"):
        s.read_rate()
    s.stop()
    got = s.take()
    assert [x.seq for x in got] == list(range(len(got)))
    t = np.array([x.t_s for x in got])
    assert np.all(np.diff(t) >= 0)
    w = np.array([x.wrench for x in got])
    np.testing.assert_allclose(w, np.broadcast_to(LOAD + ZERO_OFFSET, w.shape), atol=0.5 / 50)
    assert s.faults() == []
    assert s.read_rate() == 200.0  # commands work again once stopped


def test_bias_zeroes_and_unbias_restores(pair: tuple[FtEmulator, RftSensor]) -> None:
    _, s = pair
    s.start()
    s.set_bias(True)  # executable while streaming
    time.sleep(0.1)
    s.take()
    _until(lambda: s.packets > 0 and bool(s.take()))
    np.testing.assert_allclose(s.latest().wrench, 0.0, atol=1e-9)  # type: ignore[union-attr]
    s.set_bias(False)
    time.sleep(0.1)
    np.testing.assert_allclose(s.latest().wrench, LOAD + ZERO_OFFSET, atol=0.01)  # type: ignore[union-attr]


def test_overload_is_typed_per_axis_and_counted() -> None:
    emu, s = _open("overload=Fz@0.3+0.3")
    try:
        s.start()
        _until(lambda: bool(s.latest() and s.latest().overload))  # type: ignore[union-attr]
        with pytest.raises(FtOverloadError) as info:
            s.check()
        assert info.value.axes == ("Fz",)
        _until(lambda: not s.latest().overload)  # type: ignore[union-attr]
        s.stop()
        assert s.overload_counts()["Fz"] == 1
        assert s.faults() == []
    finally:
        s.close()
        emu.stop()


def test_stall_is_silence_then_recovers() -> None:
    emu, s = _open("stall@0.5+0.6")
    try:
        s.start()
        _until(lambda: any(isinstance(f, FtSilentError) for f in s.faults()))
        with pytest.raises(FtSilentError) as info:
            s.check()
        assert info.value.silent_ms > 150
        _until(lambda: s.faults() == [])  # packets again after the stall
    finally:
        s.close()
        emu.stop()


def test_damaged_packets_cost_packets_never_values() -> None:
    emu, s = _open("crc=0.2,truncate=0.1,garbage=0.2,seed=5")
    try:
        s.start()
        _until(lambda: s.packets >= 200)
        with pytest.raises(FtChecksumError) as info:
            s.check()
        assert info.value.rate > 0.05
        s.stop()
        w = np.array([x.wrench for x in s.take()])
        np.testing.assert_allclose(w, np.broadcast_to(LOAD + ZERO_OFFSET, w.shape), atol=0.5 / 50)
        st = s.reader_stats()
        assert st["bad_checksum"] > 0 and st["bad_frame"] > 0
    finally:
        s.close()
        emu.stop()


def test_unplug_mid_stream_is_port_gone_and_keeps_what_came() -> None:
    emu, s = _open("unplug@0.8")
    try:
        s.start()
        _until(lambda: not s.connected)
        with pytest.raises(FtPortGoneError):
            s.check()
        assert s.packets > 10
        assert len(s.take()) == s.packets
        with pytest.raises(FtPortGoneError):
            s.read_rate()
    finally:
        s.close()
        emu.stop()


def test_no_sensor_on_the_port() -> None:
    with pytest.raises(FtPortGoneError, match="cannot open"):
        RftSensor("/nonexistent/tty").connect()
    with FtEmulator(baud=FAST, faults="stall@0") as emu:
        s = RftSensor(emu.port_path, baud=FAST, reply_timeout_s=0.2)
        with pytest.raises(FtCommandError, match="no reply"):
            s.connect()
        assert not s.connected
