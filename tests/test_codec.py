"""Codec: round trip of every signal, clamping, E2E CRC and counter, decode never raises."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.checks import FrameError
from dbc.codec import FIELD_MAP, REQUIRED, VehicleCodec, load_codec, next_counter

CODEC = load_codec()
MESSAGES = CODEC.messages


def _crc8_h2f(data: bytes) -> int:
    """Independent bitwise CRC-8H2F (poly 0x2F, init 0xFF, xor-out 0xFF, no reflection)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _mid_fields(codec: VehicleCodec, message: str) -> dict[str, float]:
    return {s.field: (s.minimum + s.maximum) / 2 for s in codec.signal_specs(message)}


def _fields_strategy(message: str) -> st.SearchStrategy[dict[str, float]]:
    return st.fixed_dictionaries(
        {
            s.field: st.floats(s.minimum, s.maximum, allow_nan=False, allow_infinity=False)
            for s in CODEC.signal_specs(message)
        }
    )


def test_codec_tables() -> None:
    assert set(MESSAGES) == set(REQUIRED)
    assert CODEC.frame_ids["BMS_PackStatus"] == 0x110
    # every frame at 100 ms but the section 6 weight command (1 s: a slow command, 3 s to stale)
    assert CODEC.period_ms == {**dict.fromkeys(MESSAGES, 100), "EMS_WeightCmd": 1000}
    assert len(set(CODEC.data_id.values())) == len(MESSAGES)
    assert CODEC.fields_of("BMS_PackStatus") == ("pack_voltage_v", "pack_current_a", "soc_pct")
    assert CODEC.choices["apu_state"][2] == "Running"
    assert CODEC.message_of_id(0x201) == "EMS_Status" and CODEC.message_of_id(0x7FF) is None
    for message in MESSAGES:
        for spec in CODEC.signal_specs(message):
            assert FIELD_MAP[spec.name] == spec.field


@pytest.mark.parametrize("message", MESSAGES)
def test_round_trip_every_signal_within_half_lsb(message: str) -> None:
    @settings(max_examples=150, deadline=None, derandomize=True)
    @given(fields=_fields_strategy(message), counter=st.integers(0, 15))
    def check(fields: dict[str, float], counter: int) -> None:
        encoded = CODEC.encode_report(message, fields, counter)
        assert encoded.clamped == ()
        assert len(encoded.data) == 8
        decoded = CODEC.decode(CODEC.frame_ids[message], encoded.data)
        assert decoded.ok, decoded
        assert decoded.error is None and decoded.message == message
        assert decoded.counter == counter
        assert set(decoded.fields) == set(fields)
        for spec in CODEC.signal_specs(message):
            got, want = decoded.fields[spec.field], fields[spec.field]
            assert abs(got - want) <= 0.5 * spec.scale * (1 + 1e-9), (spec.name, got, want)

    check()


@pytest.mark.parametrize("message", MESSAGES)
def test_range_endpoints_round_trip_exactly(message: str) -> None:
    for pick in (lambda s: s.minimum, lambda s: s.maximum):
        fields = {s.field: pick(s) for s in CODEC.signal_specs(message)}
        decoded = CODEC.decode(CODEC.frame_ids[message], CODEC.encode(message, fields, 0))
        assert decoded.ok, decoded
        for spec in CODEC.signal_specs(message):
            assert decoded.fields[spec.field] == pytest.approx(pick(spec), abs=1e-9)


@pytest.mark.parametrize("message", MESSAGES)
def test_clamping_reports_and_bounds_every_signal(message: str) -> None:
    specs = CODEC.signal_specs(message)
    for too_far, expect in ((1e12, "maximum"), (-1e12, "minimum"), (math.inf, "maximum")):
        fields = {s.field: too_far for s in specs}
        encoded = CODEC.encode_report(message, fields, 1)
        assert set(encoded.clamped) == {s.field for s in specs}
        decoded = CODEC.decode(CODEC.frame_ids[message], encoded.data)
        assert decoded.ok
        for spec in specs:
            assert decoded.fields[spec.field] == pytest.approx(getattr(spec, expect), abs=1e-9)


def test_clamp_examples_and_nan() -> None:
    encoded = CODEC.encode_report(
        "BMS_PackStatus",
        {"pack_voltage_v": 350.0, "pack_current_a": 2500.0, "soc_pct": math.nan},
        0,
    )
    assert encoded.clamped == ("pack_current_a", "soc_pct")
    fields = CODEC.decode(0x110, encoded.data).fields
    assert fields == {"pack_voltage_v": 350.0, "pack_current_a": 1600.0, "soc_pct": 0.0}
    demand = CODEC.encode_report("EMS_ApuDemand", {"apu_power_demand_w": 40e3, "apu_enable": 1}, 0)
    assert demand.clamped == ("apu_power_demand_w",)
    assert CODEC.decode(0x200, demand.data).fields["apu_power_demand_w"] == 35000


def test_unknown_or_missing_fields_raise_value_error() -> None:
    with pytest.raises(ValueError, match="missing fields \\['soc_pct'\\]"):
        CODEC.encode("BMS_PackStatus", {"pack_voltage_v": 1, "pack_current_a": 1}, 0)
    fields = _mid_fields(CODEC, "BMS_PackStatus") | {"soc_frac": 0.5}
    with pytest.raises(ValueError, match="unknown fields \\['soc_frac'\\]"):
        CODEC.encode("BMS_PackStatus", fields, 0)
    with pytest.raises(ValueError, match="unknown message"):
        CODEC.encode("BMS_Nope", {}, 0)


@pytest.mark.parametrize("message", MESSAGES)
def test_crc_is_profile2_over_bytes_1_to_7_and_data_id(message: str) -> None:
    data = CODEC.encode(message, _mid_fields(CODEC, message), 9)
    assert data[0] == _crc8_h2f(data[1:] + bytes([CODEC.data_id[message]]))
    assert data[1] & 0x0F == 9


def test_crc_known_value() -> None:
    # CRC-8/AUTOSAR catalogue check value for "123456789" is 0xDF.
    assert _crc8_h2f(b"123456789") == 0xDF


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    message=st.sampled_from(MESSAGES),
    byte=st.integers(0, 7),
    flips=st.integers(1, 255),
    counter=st.integers(0, 15),
)
def test_any_corruption_within_one_byte_is_bad_crc(
    message: str, byte: int, flips: int, counter: int
) -> None:
    data = bytearray(CODEC.encode(message, _mid_fields(CODEC, message), counter))
    data[byte] ^= flips  # any error burst of <= 8 bits is caught by an 8-bit CRC
    decoded = CODEC.decode(CODEC.frame_ids[message], bytes(data))
    assert not decoded.ok
    assert decoded.error is FrameError.BAD_CRC and decoded.error == "bad_crc"
    assert decoded.message == message and decoded.counter is None and not decoded.fields


def test_crc_override_and_masquerade_detected() -> None:
    fields = _mid_fields(CODEC, "BMS_PackStatus")
    good = CODEC.encode("BMS_PackStatus", fields, 4)
    forced = CODEC.encode_raw("BMS_PackStatus", fields, 4, crc=good[0] ^ 0x01)
    assert forced[1:] == good[1:]
    assert CODEC.decode(0x110, forced).error == FrameError.BAD_CRC
    # The same bytes under the other BMS id fail: distinct data ids.
    assert CODEC.decode(0x111, good).error == FrameError.BAD_CRC


def test_encode_raw_out_of_range_is_flagged_on_decode() -> None:
    data = CODEC.encode_raw(
        "BMS_PackStatus", {"pack_voltage_v": 350.0, "pack_current_a": -1630.0, "soc_pct": 120.0}, 2
    )
    decoded = CODEC.decode(0x110, data)
    assert not decoded.ok and decoded.error == FrameError.OUT_OF_RANGE
    assert decoded.detail == "pack_current_a,soc_pct"
    assert decoded.counter == 2 and decoded.fields["soc_pct"] == pytest.approx(120.0)
    clamped = CODEC.encode_raw(
        "BMS_PackStatus",
        {"pack_voltage_v": 350.0, "pack_current_a": -1630.0, "soc_pct": 120.0},
        2,
        clamp=True,
    )
    assert CODEC.decode(0x110, clamped).ok


def test_counter_is_taken_mod_16_and_next_counter_wraps() -> None:
    fields = _mid_fields(CODEC, "VCU_Vehicle")
    assert CODEC.decode(0x130, CODEC.encode("VCU_Vehicle", fields, 17)).counter == 1
    assert [next_counter(c) for c in (0, 14, 15)] == [1, 15, 0]


def test_bad_length_unknown_id_and_buffer_types() -> None:
    data = CODEC.encode("APU_Status", _mid_fields(CODEC, "APU_Status"), 3)
    short = CODEC.decode(0x120, data[:7])
    assert short.error == FrameError.BAD_LENGTH and short.message == "APU_Status"
    assert short.detail == "7 bytes"
    assert CODEC.decode(0x120, data + b"\x00").error == FrameError.BAD_LENGTH
    unknown = CODEC.decode(0x7DF, data)
    assert unknown.error == FrameError.UNKNOWN_ID and unknown.message is None
    assert CODEC.decode(0x120, bytearray(data)).ok
    assert CODEC.decode(0x120, memoryview(data)).ok


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    arbitration_id=st.one_of(
        st.sampled_from(sorted(CODEC.frame_ids.values())), st.integers(0, 0x7FF)
    ),
    data=st.binary(min_size=0, max_size=12),
)
def test_decode_never_raises(arbitration_id: int, data: bytes) -> None:
    decoded = CODEC.decode(arbitration_id, data)
    assert decoded.ok == (decoded.error is None)
    assert decoded.frame_id == arbitration_id
    if decoded.ok:
        assert decoded.message is not None and len(decoded.fields) > 0


def test_default_path_and_explicit_path_agree() -> None:
    from dbc import DEFAULT_DBC_PATH

    other = load_codec(str(DEFAULT_DBC_PATH))
    fields = _mid_fields(other, "EMS_Status")
    assert other.encode("EMS_Status", fields, 5) == CODEC.encode("EMS_Status", fields, 5)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_table_crc_equals_cantools_profile2(payload: bytes, data_id: int) -> None:
    from dbc.protection import profile2_crc, profile2_crc_reference

    assert profile2_crc(payload, data_id) == profile2_crc_reference(payload, data_id)
