"""RFT packets and the fault spec: the manual's bytes, round trips, resynchronisation."""

from __future__ import annotations

import numpy as np
import pytest

from forbal_core.drivers.ft import tables as tb
from forbal_core.drivers.ft.faults import FtFaultSpecError, parse_ft_faults
from forbal_core.drivers.ft.protocol import (
    FtProtocolError,
    PacketReader,
    checksum,
    decode_ft,
    decode_string,
    encode_command,
    encode_ft,
    encode_response,
    encode_string,
    ft_counts,
    overload_bits,
    overloaded_axes,
    valid,
)


def test_start_command_is_the_manuals_worked_example() -> None:
    assert encode_command(tb.CMD_START) == bytes.fromhex("550B000000000000000BAA")
    assert len(encode_command(tb.CMD_SET_FILTER, 1, 6)) == tb.COMMAND_SIZE
    assert len(encode_response(tb.CMD_READ_MODEL)) == tb.RESPONSE_SIZE


def test_checksum_is_the_data_sum_mod_256() -> None:
    pkt = encode_command(tb.CMD_SET_FILTER, 0xFF, 0xFF, 0xFF)
    assert pkt[-2] == (0x08 + 3 * 0xFF) % 256 == checksum(pkt[1:-2])
    assert valid(pkt)
    assert not valid(pkt[:-2] + bytes([pkt[-2] ^ 1]) + pkt[-1:])
    with pytest.raises(FtProtocolError):
        encode_command(1, *range(8))  # 9 data bytes


@pytest.mark.parametrize("model", sorted(tb.MODELS))
def test_ft_values_round_trip_with_each_models_dividers(model: str) -> None:
    m = tb.MODELS[model]
    rng = np.random.default_rng(3)
    counts = rng.integers(-32768, 32768, 6)
    pkt = encode_ft(tb.CMD_START, counts, overload=0x21)
    assert valid(pkt) and pkt[1] == tb.CMD_START
    np.testing.assert_array_equal(ft_counts(pkt), counts)
    wrench, bits = decode_ft(pkt, m.dividers)
    np.testing.assert_allclose(wrench, counts / np.asarray(m.dividers))
    assert bits == 0x21 and overloaded_axes(bits) == ("Fx", "Tz")


def test_values_are_big_endian_signed() -> None:
    pkt = encode_ft(tb.CMD_READ_FT, [-1, 256, 1, -32768, 32767, 0])
    assert pkt[2:4] == b"\xff\xff" and pkt[4:6] == b"\x01\x00" and pkt[8:10] == b"\x80\x00"
    wrench, _ = decode_ft(pkt, tb.MODELS["RFT40-SA01"].dividers)
    np.testing.assert_allclose(wrench, [-0.02, 5.12, 0.02, -16.384, 16.3835, 0.0])


def test_overload_bits_follow_the_manual() -> None:
    assert tb.OVERLOAD_BITS == {"Fx": 32, "Fy": 16, "Fz": 8, "Tx": 4, "Ty": 2, "Tz": 1}
    assert overload_bits(["Fz", "Tx"]) == 0x0C
    assert overloaded_axes(0xFF) == tb.AXES  # reserved bits 7-6 ignored
    with pytest.raises(FtProtocolError, match="allowed: Fx"):
        overload_bits(["Mz"])


def test_strings_are_nul_padded_and_decoded() -> None:
    pkt = encode_response(tb.CMD_READ_MODEL, encode_string("RFT40-SA01"))
    assert decode_string(pkt) == "RFT40-SA01"
    with pytest.raises(FtProtocolError):
        encode_string("X" * 16)


def _stream(n: int) -> list[bytes]:
    return [encode_ft(tb.CMD_START, [k, -k, 2 * k, 0, 1, -1]) for k in range(n)]


def test_reader_takes_any_chunking() -> None:
    pkts = _stream(20)
    data = b"".join(pkts)
    r = PacketReader()
    got = [p for b in data for p in r.feed(bytes([b]))]
    assert got == pkts and r.stats.packets == 20 and r.pending == 0


def test_reader_resynchronises_after_garbage_truncation_and_bad_checksums() -> None:
    pkts = _stream(12)
    bad_sum = pkts[3][:17] + bytes([(pkts[3][17] + 1) % 256]) + pkts[3][18:]
    data = (
        b"\x00\x55\xaa\x55\x13"  # garbage, with start and end bytes in it
        + pkts[0]
        + pkts[1][:7]  # truncated
        + pkts[2]
        + bad_sum
        + b"".join(pkts[4:])
    )
    r = PacketReader()
    got = r.feed(data)
    assert got == [pkts[0], pkts[2], *pkts[4:]]  # every intact packet, nothing invented
    assert r.stats.bad_checksum == 1
    assert r.stats.bad_frame >= 2
    assert r.stats.skipped_bytes > 0


def test_reader_rejects_unknown_ids_and_sizes() -> None:
    bogus = encode_response(0x0D)  # reserved ID
    r = PacketReader(ids=[tb.CMD_START])
    assert r.feed(bogus + encode_ft(tb.CMD_START, [0] * 6)) == [encode_ft(tb.CMD_START, [0] * 6)]
    with pytest.raises(FtProtocolError):
        PacketReader(12)


def test_random_noise_never_yields_a_wrong_packet() -> None:
    # Garbage between packets may cost packets, never produce a value that was not sent.
    rng = np.random.default_rng(11)
    pkts = _stream(300)
    data = bytearray()
    for p in pkts:
        data += rng.integers(0, 256, int(rng.integers(0, 4)), dtype=np.uint8).tobytes() + p
    got = PacketReader(ids=[tb.CMD_START]).feed(bytes(data))
    assert set(got) <= set(pkts)
    assert len(got) >= 280


def test_fault_spec_parses_and_refuses() -> None:
    f = parse_ft_faults(
        "unplug@9,stall@2+0.5,noise=0.1,drift=0.02/0.001,overload=Fz@3,crc=0.1,seed=4"
    )
    assert f.unplug_s == 9 and f.stalled(2.2) and not f.stalled(2.6)
    assert f.noise == (0.1, 0.1 / 40) and f.drift == (0.02, 0.001)
    assert f.overloaded_axes(3.1) == [2] and f.overloaded_axes(3.6) == []
    assert f.crc == 0.1 and f.seed == 4
    assert parse_ft_faults(None).stalls == []
    for bad in ("crc=2", "overload=Mz@1", "stall@x", "unplug", "bogus=1"):
        with pytest.raises(FtFaultSpecError):
            parse_ft_faults(bad)
