"""The vehicle DBC: loads strictly, carries cycle times and E2E data ids, matches its README,
and a broken copy gives a one-line DbcError naming file, message and signal."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from dbc import DEFAULT_DBC_PATH
from dbc.codec import FIELD_MAP, REQUIRED, DbcError, load_codec

NODES = {"BMS", "APU", "VCU", "EMS", "PLANT"}
EXPECTED_IDS = {
    "SIM_Step": 0x050,
    "BMS_PackStatus": 0x110,
    "BMS_CellStatus": 0x111,
    "APU_Status": 0x120,
    "VCU_Vehicle": 0x130,
    "EMS_WeightCmd": 0x140,
    "EMS_ApuDemand": 0x200,
    "EMS_Status": 0x201,
}
EXPECTED_SENDERS = {
    "SIM_Step": "PLANT",
    "BMS_PackStatus": "BMS",
    "BMS_CellStatus": "BMS",
    "APU_Status": "APU",
    "VCU_Vehicle": "VCU",
    "EMS_WeightCmd": "VCU",
    "EMS_ApuDemand": "EMS",
    "EMS_Status": "EMS",
}


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    db = cantools.database.load_file(DEFAULT_DBC_PATH, strict=True)
    assert isinstance(db, cantools.database.can.Database)
    return db


def test_default_path_points_at_the_dbc() -> None:
    assert DEFAULT_DBC_PATH.name == "lotus_414e.dbc"
    assert DEFAULT_DBC_PATH.is_file()


def test_strict_load_and_every_message_has_cycle_time_and_data_id(db) -> None:
    assert {m.name for m in db.messages} == set(EXPECTED_IDS)
    assert {n.name for n in db.nodes} == NODES
    for msg in db.messages:
        assert msg.frame_id == EXPECTED_IDS[msg.name]
        assert not msg.is_extended_frame and msg.frame_id <= 0x7FF
        assert msg.length == 8
        assert msg.senders == [EXPECTED_SENDERS[msg.name]]
        cycle_ms = 1000 if msg.name == "EMS_WeightCmd" else 100  # a slow command, 3 s to stale
        assert msg.dbc.attributes["GenMsgCycleTime"].value == cycle_ms
        assert msg.cycle_time == cycle_ms
        assert 0 <= msg.dbc.attributes["E2EDataId"].value <= 255
        for sig in msg.signals:
            assert sig.byte_order == "little_endian", sig.name
            assert sig.minimum is not None and sig.maximum is not None, sig.name
    data_ids = [m.dbc.attributes["E2EDataId"].value for m in db.messages]
    assert len(set(data_ids)) == len(data_ids)


def test_header_layout_crc_byte0_counter_bits_8_to_11(db) -> None:
    for msg in db.messages:
        crc = msg.get_signal_by_name(f"{msg.name}_CRC")
        counter = msg.get_signal_by_name(f"{msg.name}_Counter")
        assert (crc.start, crc.length, crc.is_signed) == (0, 8, False)
        assert (counter.start, counter.length, counter.is_signed) == (8, 4, False)
        assert (counter.minimum, counter.maximum) == (0, 15)


def test_value_tables(db) -> None:
    apu_state = db.get_message_by_name("APU_Status").get_signal_by_name("APU_State")
    assert {k: str(v) for k, v in apu_state.choices.items()} == {
        0: "Off",
        1: "Starting",
        2: "Running",
        3: "Stopping",
        4: "Fault",
    }
    mode = db.get_message_by_name("EMS_Status").get_signal_by_name("EMS_Mode")
    assert str(mode.choices[2]) == "ChargeSustaining"
    window = db.get_message_by_name("EMS_Status").get_signal_by_name("EMS_ChosenWindow")
    assert str(window.choices[31]) == "None"


def test_suggested_resolutions(db) -> None:
    current = db.get_message_by_name("BMS_PackStatus").get_signal_by_name("BMS_PackCurrent")
    assert (current.scale, current.is_signed, current.minimum, current.maximum) == (
        0.05,
        True,
        -1600,
        1600,
    )
    demand = db.get_message_by_name("EMS_ApuDemand").get_signal_by_name("EMS_ApuPowerDemand")
    assert (demand.scale, demand.length, demand.maximum, demand.unit) == (1, 16, 35000, "W")


def test_cantools_dump_cli_loads_it() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DEFAULT_DBC_PATH)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "BMS_PackStatus" in proc.stdout and "Cycle time:     100 ms" in proc.stdout


def test_required_and_field_map_cover_every_payload_signal(db) -> None:
    for name, signals in REQUIRED.items():
        msg = db.get_message_by_name(name)
        assert {s.name for s in msg.signals} == set(signals)
        for sig in signals[2:]:
            assert sig in FIELD_MAP
    fields = list(FIELD_MAP.values())
    assert len(set(fields)) == len(fields)


def test_readme_data_id_table_matches_dbc(db) -> None:
    text = (DEFAULT_DBC_PATH.parent / "README.md").read_text()
    rows = dict(re.findall(r"^\| (\w+) \| 0x[0-9a-f]+ \| 0x[0-9a-f]+ \((\d+)\) \|$", text, re.M))
    assert {m.name: m.dbc.attributes["E2EDataId"].value for m in db.messages} == {
        k: int(v) for k, v in rows.items()
    }


def _broken_copy(tmp_path: Path, drop: str = "", replace: tuple[str, str] = ("", "")) -> Path:
    lines = DEFAULT_DBC_PATH.read_text().splitlines(keepends=True)
    text = "".join(line for line in lines if not (drop and drop in line))
    if replace[0]:
        assert replace[0] in text
        text = text.replace(*replace)
    path = tmp_path / "broken.dbc"
    path.write_text(text)
    return path


def test_missing_required_signal_names_signal_and_file(tmp_path) -> None:
    path = _broken_copy(tmp_path, drop="SG_ BMS_SoC ")
    with pytest.raises(DbcError) as info:
        load_codec(path)
    text = str(info.value)
    assert "BMS_SoC" in text and "BMS_PackStatus" in text and str(path) in text
    assert "\n" not in text
    assert info.value.signal == "BMS_SoC" and info.value.path == str(path)


def test_missing_message_names_message(tmp_path) -> None:
    text = DEFAULT_DBC_PATH.read_text()
    block = re.search(r"BO_ 288 APU_Status:.*?\n\n", text, re.S)
    assert block is not None
    path = tmp_path / "no_apu.dbc"
    path.write_text(re.sub(r"^.*\b288\b.*\n", "", text.replace(block.group(0), ""), flags=re.M))
    with pytest.raises(DbcError, match=r"no_apu\.dbc: message APU_Status: missing"):
        load_codec(path)


def test_missing_cycle_time_and_data_id(tmp_path) -> None:
    path = _broken_copy(tmp_path, drop='BA_ "GenMsgCycleTime" BO_ 273 ')
    with pytest.raises(DbcError, match="BMS_CellStatus: GenMsgCycleTime"):
        load_codec(path)
    path = _broken_copy(tmp_path, drop='BA_ "E2EDataId" BO_ 304 ')
    with pytest.raises(DbcError, match="VCU_Vehicle: attribute E2EDataId missing"):
        load_codec(path)


def test_duplicate_data_id_and_bad_range_rejected(tmp_path) -> None:
    path = _broken_copy(tmp_path, replace=("BO_ 273 18;", "BO_ 273 17;"))
    with pytest.raises(DbcError, match="E2EDataId 17 already used by BMS_PackStatus"):
        load_codec(path)
    path = _broken_copy(tmp_path, replace=('(0.01,0) [0|100] "%"', '(0.01,0) [0|200] "%"'))
    with pytest.raises(DbcError, match="signal BMS_SoC: range"):
        load_codec(path)


def test_missing_file_and_unparsable_file(tmp_path) -> None:
    with pytest.raises(DbcError, match="nope.dbc: no such file"):
        load_codec(tmp_path / "nope.dbc")
    overlap = _broken_copy(tmp_path, replace=("SG_ BMS_SoC : 48|14@1+", "SG_ BMS_SoC : 40|14@1+"))
    with pytest.raises(DbcError, match="cannot load") as info:
        load_codec(overlap)
    assert "\n" not in str(info.value)
