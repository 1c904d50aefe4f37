"""A bus map bound to the DBC messages it names: every rule of dbc/busmap.py checked, and the
resolved layout the codec runs on (frame id and format, cycle time, protection, signals).

PURE apart from reading cantools message objects. :func:`bind` raises :class:`BusMapError`,
one line naming the map line (``rig.toml:14``), the DBC file, the message and the signal.
Signals are checked and converted in ``dbc/signal_spec.py``; protections resolved here run
in ``dbc/protection.py``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dbc.busmap import (
    FIELD_DEFS,
    FIELDS,
    STEP_FIELDS,
    WEIGHT_FIELDS,
    BusMap,
    BusMapError,
    FieldDef,
    FieldMap,
    MessageMap,
    e2e_message_map,
)
from dbc.messages import STEP_MESSAGE, WEIGHT_MESSAGE
from dbc.protection import CHECKSUM_KINDS, BitField, Protection, signal_bits
from dbc.signal_spec import DbcMessage, SignalSpec, map_error, nearest_zero, signal_spec

DATA_ID_ATTRIBUTE = "E2EDataId"
BRS_ATTRIBUTE = "CANFD_BRS"
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


@dataclass(frozen=True)
class BoundMessage:
    name: str
    path: str
    db_message: Any
    frame_id: int
    is_extended_id: bool
    is_fd: bool
    bitrate_switch: bool
    length: int
    cycle_ms: int
    direction: str  # "in" (to the gateway), "out" (from it), "step" (lock-step frame), "cmd" (weights)
    protection: Protection
    signals: tuple[SignalSpec, ...]
    protection_signals: frozenset[str]  # DBC signals the protection writes
    extras: Mapping[str, float] = field(default_factory=dict)  # unmapped DBC signals: value sent
    where: str = ""  # the map line of the message's entry

    @property
    def key(self) -> tuple[int, bool]:
        return (self.frame_id, self.is_extended_id)


@dataclass(frozen=True)
class Binding:
    bus_map: BusMap
    messages: Mapping[str, BoundMessage]  # inbound (field order), the step frame, outbound
    field_message: Mapping[str, str]  # mapped field -> rig message
    groups: Mapping[str, tuple[str, ...]]  # our group -> rig messages carrying its fields
    absent: frozenset[str]


def bind(bus_map: BusMap, messages: Mapping[str, DbcMessage], step: DbcMessage,
         command: DbcMessage | None = None) -> Binding:
    """Check ``bus_map`` against the loaded ``messages`` (``step``: our SIM_Step, used when the
    DBCs do not define one; ``command``: our EMS_WeightCmd, likewise, None = no weight command
    unless the DBCs define one) and resolve it. Raises BusMapError (one line)."""
    paths = ", ".join(sorted({m.path for m in messages.values()})) or "(no DBC)"
    absent = _check_coverage(bus_map, paths)
    by_message: dict[str, list[FieldMap]] = {}
    for fm in sorted(bus_map.fields, key=lambda f: _ORDER[f.field]):
        if fm.message not in messages:
            raise BusMapError(fm.where, paths, f"missing from the DBC (mapped by fields.{fm.field})", fm.message)
        by_message.setdefault(fm.message, []).append(fm)
    for mm in bus_map.messages:
        if mm.message not in by_message:
            raise BusMapError(mm.where, paths, "carries no mapped field (remove its [bus_map.messages] entry)",
                              mm.message)
    bound: dict[str, BoundMessage] = {}
    for name, fms in by_message.items():
        entry = bus_map.message_map(name)
        if entry is None:
            raise BusMapError(fms[0].where, messages[name].path, "no [bus_map.messages] entry: state its "
                              "protection (none, counter, e2e_profile2, e2e_profile5, xor, crc8_j1850)", name)
        bound[name] = _bind_message(messages[name], fms, entry)
    step_message = messages.get(STEP_MESSAGE, step)
    step_bound = _bind_step(step_message, bus_map, messages)
    inbound = {n: b for n, b in bound.items() if b.direction == "in"}
    outbound = {n: b for n, b in bound.items() if b.direction == "out"}
    ordered = {**inbound, STEP_MESSAGE: step_bound, **outbound}
    command = messages.get(WEIGHT_MESSAGE, command)
    if command is not None:
        ordered[WEIGHT_MESSAGE] = _bind_command(command, bus_map, messages, step_bound)
    _check_data_ids(ordered)
    _check_output_periods(outbound, bus_map)
    field_message = {fm.field: fm.message for fm in bus_map.fields}
    groups: dict[str, tuple[str, ...]] = {}
    for d in FIELDS:
        if d.name in field_message and field_message[d.name] not in groups.get(d.group, ()):
            groups[d.group] = (*groups.get(d.group, ()), field_message[d.name])
        groups.setdefault(d.group, ())
    return Binding(bus_map, ordered, field_message, groups, absent)


_ORDER = {d.name: i for i, d in enumerate(FIELDS)}


def _check_coverage(bus_map: BusMap, paths: str) -> frozenset[str]:
    mapped: dict[str, FieldMap] = {}
    for fm in bus_map.fields:
        if fm.field not in FIELD_DEFS:
            raise BusMapError(fm.where, paths, f"fields.{fm.field}: unknown field (fields: {', '.join(FIELD_DEFS)})")
        if fm.field in mapped:
            raise BusMapError(fm.where, paths, f"fields.{fm.field}: mapped twice")
        mapped[fm.field] = fm
    absent = dict(bus_map.absent)
    for name, where in bus_map.absent:
        d = FIELD_DEFS.get(name)
        if d is None:
            raise BusMapError(where, paths, f"fields.{name}: unknown field (fields: {', '.join(FIELD_DEFS)})")
        if name in mapped:
            raise BusMapError(where, paths, f"fields.{name}: both mapped and declared absent")
        if d.required:
            raise BusMapError(where, paths, f"fields.{name} cannot be absent ({d.fallback.removeprefix('required: ')})")
    for d in FIELDS:
        if d.name not in mapped and d.name not in absent:
            raise BusMapError(bus_map.source, paths, f"fields.{d.name} ({d.meaning}) is neither mapped nor "
                              f"declared absent (absent: {d.fallback})")
    return frozenset(absent)


def _bind_message(msg: DbcMessage, fms: list[FieldMap], mm: MessageMap) -> BoundMessage:
    m = msg.message
    directions = {FIELD_DEFS[f.field].inbound for f in fms}
    if len(directions) > 1:
        out = next(f.field for f in fms if not FIELD_DEFS[f.field].inbound)
        raise map_error(mm.where, msg, f"carries fields read by the gateway and {out}, which it sends: "
                    "a frame has one sender")
    if m.is_multiplexed():
        raise map_error(mm.where, msg, "multiplexed messages are not supported")
    lengths = FD_LENGTHS if m.is_fd else FD_LENGTHS[:9]
    if m.length not in lengths:
        kind = "CAN FD" if m.is_fd else "classic CAN (set VFrameFormat for CAN FD)"
        raise map_error(mm.where, msg, f"length {m.length} bytes is not a {kind} frame length")
    cycle = mm.cycle_time_ms or (m.cycle_time or 0)
    if cycle <= 0:
        raise map_error(mm.where, msg, "GenMsgCycleTime missing or not > 0, and no cycle_time_ms in the map")
    by_name = {s.name: s for s in m.signals}
    specs: list[SignalSpec] = []
    used: dict[str, str] = {}
    for fm in fms:
        sig = by_name.get(fm.signal)
        if sig is None:
            raise map_error(fm.where, msg, f"missing (mapped to {fm.field})", fm.signal)
        if fm.signal in used:
            raise map_error(fm.where, msg, f"carries both {used[fm.signal]} and {fm.field}", fm.signal)
        used[fm.signal] = fm.field
        specs.append(signal_spec(msg, sig, fm, FIELD_DEFS[fm.field]))
    protection, protection_signals = _protection(msg, mm, set(used))
    extras = {s.name: nearest_zero(s) for s in m.signals if s.name not in used and s.name not in protection_signals}
    attr = m.dbc.attributes.get(BRS_ATTRIBUTE) if m.dbc is not None else None
    brs = bool(m.is_fd and (attr is None or int(attr.value) == 1))
    return BoundMessage(m.name, msg.path, m, m.frame_id, bool(m.is_extended_frame), bool(m.is_fd), brs,
                        m.length, int(cycle), "in" if directions == {True} else "out", protection,
                        tuple(specs), frozenset(protection_signals), extras, mm.where)


def _bind_step(step: DbcMessage, bus_map: BusMap, messages: Mapping[str, DbcMessage]) -> BoundMessage:
    where = bus_map.source
    fms = [FieldMap(f, STEP_MESSAGE, s, where=where) for s, f in STEP_FIELDS.items()]
    by_name = {s.name: s for s in step.message.signals}
    for fm in fms:
        if fm.signal not in by_name:
            raise map_error(where, step, "missing (the lock-step frame's)", fm.signal)
    specs = tuple(signal_spec(step, by_name[fm.signal], fm, _STEP_DEF[fm.field]) for fm in fms)
    protection, protection_signals = _protection(step, e2e_message_map(STEP_MESSAGE, where), set(STEP_FIELDS))
    frame_id = step.message.frame_id if bus_map.step_frame_id < 0 else bus_map.step_frame_id
    extended = bool(step.message.is_extended_frame) or frame_id > 0x7FF
    for other in messages.values():
        m = other.message
        if m.name != STEP_MESSAGE and (m.frame_id, bool(m.is_extended_frame)) == (frame_id, extended):
            raise BusMapError(where, other.path, f"id {frame_id:#x} is also the lock-step frame {STEP_MESSAGE}'s: "
                              "set step_frame_id in [bus_map] to a free id", m.name)
    cycle = int(step.message.cycle_time or 100)
    return BoundMessage(STEP_MESSAGE, step.path, step.message, frame_id, extended, False, False,
                        step.message.length, cycle, "step", protection, specs, frozenset(protection_signals))


_STEP_DEF = {f: FieldDef(f, STEP_MESSAGE, "", True, True, "") for f in STEP_FIELDS.values()}
_WEIGHT_UNITS = {"wear_weight_kg_per_pct": "kg/%", "zone_weight": "1"}
_WEIGHT_DEF = {f: FieldDef(f, WEIGHT_MESSAGE, _WEIGHT_UNITS[f], True, False, "")
               for f in WEIGHT_FIELDS.values()}


def _bind_command(cmd: DbcMessage, bus_map: BusMap, messages: Mapping[str, DbcMessage],
                  step: BoundMessage) -> BoundMessage:
    """The section 6 weight command: ours like SIM_Step (our signal names, E2E profile 2 with
    the DBC's E2EDataId), from the map's DBCs if one defines it, else from our DBC; its id must
    not be one of the rig's other messages nor the lock-step frame's."""
    where = bus_map.source
    fms = [FieldMap(f, WEIGHT_MESSAGE, s, unit=_WEIGHT_UNITS[f], where=where) for s, f in WEIGHT_FIELDS.items()]
    by_name = {s.name: s for s in cmd.message.signals}
    for fm in fms:
        if fm.signal not in by_name:
            raise map_error(where, cmd, "missing (the weight command's)", fm.signal)
    specs = tuple(signal_spec(cmd, by_name[fm.signal], fm, _WEIGHT_DEF[fm.field]) for fm in fms)
    protection, protection_signals = _protection(cmd, e2e_message_map(WEIGHT_MESSAGE, where), set(WEIGHT_FIELDS))
    key = (cmd.message.frame_id, bool(cmd.message.is_extended_frame))
    clashes = [m for m in messages.values() if m.message.name != WEIGHT_MESSAGE
               and (m.message.frame_id, bool(m.message.is_extended_frame)) == key]
    if clashes or key == step.key:
        other = clashes[0] if clashes else cmd
        name = clashes[0].message.name if clashes else STEP_MESSAGE
        raise BusMapError(where, other.path, f"id {key[0]:#x} is also the weight command {WEIGHT_MESSAGE}'s: define "
                          f"{WEIGHT_MESSAGE} in the rig's DBC at a free id (dbc/README.md)", name)
    cycle = int(cmd.message.cycle_time or 1000)
    return BoundMessage(WEIGHT_MESSAGE, cmd.path, cmd.message, key[0], key[1], False, False,
                        cmd.message.length, cycle, "cmd", protection, specs, frozenset(protection_signals))


def _signal_field(msg: DbcMessage, name: str, where: str) -> BitField:
    sig = next((s for s in msg.message.signals if s.name == name), None)
    if sig is None:
        raise map_error(where, msg, "missing (named by the protection)", name)
    if sig.is_signed or sig.is_float or sig.scale != 1 or sig.offset != 0:
        raise map_error(where, msg, "a counter or checksum must be unsigned, scale 1, offset 0", name)
    return BitField(signal_bits(sig.start, sig.length, sig.byte_order))


_FIXED = {  # E2E layouts as cantools computes them: (check bits, counter bits, modulus)
    "e2e_profile2": (BitField(tuple(range(0, 8))), BitField(tuple(range(8, 12))), 16),
    "e2e_profile5": (BitField(tuple(range(0, 16))), BitField(tuple(range(16, 24))), 256),
}


def _protection(msg: DbcMessage, mm: MessageMap, data_signals: set[str]) -> tuple[Protection, set[str]]:
    kind, where = mm.protection, mm.where

    def fail(detail: str, signal: str = "") -> BusMapError:
        return map_error(where, msg, f"protection {kind}: {detail}", signal)

    named: set[str] = {s for s in (mm.counter_signal, mm.checksum_signal) if s}
    wants_counter = bool(mm.counter_signal) or mm.counter_start_bit >= 0
    if kind == "none" and (named or wants_counter):
        raise fail("names a counter or checksum signal; say protection = \"counter\" or a checksum")
    check: BitField | None = None
    counter: BitField | None = None
    modulus: int | None = None
    data_id = 0
    if kind in _FIXED:
        check, counter, modulus = _FIXED[kind]
        for name, fixed in ((mm.checksum_signal, check), (mm.counter_signal, counter)):
            if name and _signal_field(msg, name, where) != fixed:
                raise fail(f"must sit at bits {fixed.positions[0]}..{fixed.positions[-1]} (Intel)", name)
        if mm.counter_start_bit >= 0:
            raise fail("the counter position is fixed by the profile")
        data_id = _data_id(msg, mm, 0xFF if kind == "e2e_profile2" else 0xFFFF)
        if msg.message.length < (2 if kind == "e2e_profile2" else 4):
            raise fail(f"frame of {msg.message.length} bytes is too short")
    else:
        if kind in CHECKSUM_KINDS:
            if not mm.checksum_signal:
                raise fail("needs checksum_signal (the byte holding it)")
            check = _signal_field(msg, mm.checksum_signal, where)
            if check.width != 8 or check.positions[0] % 8:
                raise fail("the checksum must be one whole byte", mm.checksum_signal)
        elif mm.checksum_signal:
            raise fail("names a checksum signal; use xor or crc8_j1850")
        if kind == "counter" and not wants_counter:
            raise fail("needs counter_signal, or counter_start_bit and counter_length")
        if mm.counter_signal:
            counter = _signal_field(msg, mm.counter_signal, where)
        elif mm.counter_start_bit >= 0:
            if not 1 <= mm.counter_length <= 16:
                raise fail("counter_length must be 1..16 with counter_start_bit")
            counter = BitField(tuple(range(mm.counter_start_bit, mm.counter_start_bit + mm.counter_length)))
        if counter is not None:
            modulus = mm.counter_modulus or (1 << counter.width)
            if not 2 <= modulus <= (1 << counter.width):
                raise fail(f"counter_modulus {modulus} must be 2..{1 << counter.width}")
    for bits in (check, counter):
        if bits is not None and not bits.fits(msg.message.length):
            raise fail(f"bits {min(bits.positions)}..{max(bits.positions)} outside the {msg.message.length}-byte frame")
    taken = set(check.positions if check else ()) | set(counter.positions if counter else ())
    for s in msg.message.signals:
        if s.name in named:
            continue
        overlap = taken & set(signal_bits(s.start, s.length, s.byte_order))
        if overlap:
            raise fail(f"overlaps the checksum or counter at bit {min(overlap)}; name it as "
                       "counter_signal or checksum_signal", s.name)
    if named & data_signals:
        raise fail("a field is mapped to the counter or checksum signal", sorted(named & data_signals)[0])
    return Protection(kind, check, counter, modulus, data_id), named


def _data_id(msg: DbcMessage, mm: MessageMap, hi: int) -> int:
    if mm.data_id >= 0:
        value, label = mm.data_id, "data_id"
    else:
        attr = msg.message.dbc.attributes.get(DATA_ID_ATTRIBUTE) if msg.message.dbc is not None else None
        if attr is None:
            raise map_error(mm.where, msg, f"attribute {DATA_ID_ATTRIBUTE} missing (needed by {mm.protection}; "
                        "or set data_id in the map)")
        value, label = int(attr.value), DATA_ID_ATTRIBUTE
    if not 0 <= value <= hi:
        raise map_error(mm.where, msg, f"{label} {value} outside 0..{hi}")
    return value


def _check_data_ids(messages: Mapping[str, BoundMessage]) -> None:
    seen: dict[tuple[str, int], str] = {}
    for b in messages.values():
        if b.protection.kind in _FIXED:
            other = seen.setdefault((b.protection.kind, b.protection.data_id), b.name)
            if other != b.name:
                raise BusMapError(b.where, b.path, f"{DATA_ID_ATTRIBUTE} {b.protection.data_id} already used by "
                                  f"{other} (data ids must differ so that a frame under another id fails)", b.name)


def _check_output_periods(outbound: Mapping[str, BoundMessage], bus_map: BusMap) -> None:
    periods = {b.cycle_ms for b in outbound.values()}
    if len(periods) > 1:
        text = ", ".join(f"{b.name} {b.cycle_ms} ms" for b in outbound.values())
        raise BusMapError(bus_map.source, next(iter(outbound.values())).path,
                          f"the gateway sends every output message once per tick, but their cycle times "
                          f"differ ({text}): set cycle_time_ms")
