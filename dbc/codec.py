"""Vehicle-bus codec: our named fields <-> CAN payloads of a rig's DBC, through a bus map.

Field names carry OUR units (dbc/busmap.py ``FIELDS``): pack_current_a positive = discharge,
soc_pct 0..100, power limits and traction/charger power in kW, demand in W, speed in km/h,
fuel in L, states as our value tables. The bus map says which message and signal of the
DBC carries each field and how to convert (unit factor from the DBC's unit string, sign,
state table); the default map is our own DBC (``dbc/lotus_414e.dbc``: every message AUTOSAR
E2E profile 2 with its ``E2EDataId``, see dbc/README.md). Messages here are the DBC's names;
``groups`` relate them to our logical messages (dbc/messages.py).

Encoding clamps every value into its signal's physical range (in our unit); NaN becomes 0
clamped. It never raises for out-of-range values: :meth:`encode_report` returns the clamped
field names, :meth:`encode` only the bytes. Unknown or missing field names are programming
errors and raise ``ValueError``. Decoding never raises. 29-bit ids (``is_extended_id``) and
CAN FD frames (up to 64 bytes, ``is_fd``, ``bitrate_switch``) come from the DBC. Our DBC's
``SIM_Step`` carries ``step_mode`` (0 lock-step, 1 real time) and ``EMS_Status`` ``log_fault``
(the gateway's CAN log failed); a rig map maps ``log_fault`` or declares it absent.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any

import cantools

from dbc import DEFAULT_DBC_PATH
from dbc.binding import DATA_ID_ATTRIBUTE, Binding, BoundMessage, bind
from dbc.busmap import (
    DEFAULT_BUS_MAP,
    FIELD_DEFS,
    OUR_SIGNALS,
    BusMap,
    BusMapError,
    DbcError,
)
from dbc.checks import COUNTER_MODULO, FrameError
from dbc.frames import OutFrame
from dbc.messages import STEP_MESSAGE, WEIGHT_MESSAGE
from dbc.signal_spec import DbcMessage, SignalSpec

__all__ = ["DATA_ID_ATTRIBUTE", "FIELD_MAP", "REQUIRED", "BusMapError", "DbcError", "Decoded",
           "Encoded", "MAX_DBC_BYTES", "SignalSpec", "VehicleCodec", "load_codec", "load_dbc", "next_counter"]

REQUIRED: dict[str, tuple[str, ...]] = {
    m: (f"{m}_CRC", f"{m}_Counter", *sigs) for m, sigs in OUR_SIGNALS.items()
}
"""Our DBC: message -> every signal the default map uses (CRC, counter, payload)."""

FIELD_MAP: dict[str, str] = {sig: f for sigs in OUR_SIGNALS.values() for sig, f in sigs.items()}
"""Our DBC: payload signal name -> field name."""


@dataclass(frozen=True, slots=True)
class Decoded:
    """Result of :meth:`VehicleCodec.decode`. ``fields`` use our names; do not mutate.

    ``ok`` is True only with ``error is None``. ``message`` is set whenever the id is known;
    ``counter`` whenever the check passed and the message has a counter; ``fields`` whenever
    decoding succeeded (also for ``out_of_range``, then ``detail`` lists the offending fields).
    """

    ok: bool
    message: str | None
    fields: Mapping[str, float]
    counter: int | None
    error: FrameError | None
    frame_id: int
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Encoded:
    """Payload plus the field names whose values were clamped (or NaN replaced)."""

    data: bytes
    clamped: tuple[str, ...]


_EMPTY: Mapping[str, float] = MappingProxyType({})


class VehicleCodec:
    """Encode/decode the messages of a bound bus map. Build with :func:`load_codec`."""

    def __init__(self, binding: Binding, paths: Sequence[Path]) -> None:
        self.binding = binding
        self.bus_map = binding.bus_map
        self.paths = tuple(paths)
        self.path = self.paths[0]
        self.database = _load_file(self.path)  # cantools Database of the first DBC file
        self._specs: dict[str, BoundMessage] = dict(binding.messages)
        self._by_key = {spec.key: spec for spec in self._specs.values()}
        self.frame_ids: dict[str, int] = {n: s.frame_id for n, s in self._specs.items()}
        self.period_ms: dict[str, int] = {n: s.cycle_ms for n, s in self._specs.items()}
        self.data_id: dict[str, int] = {n: s.protection.data_id for n, s in self._specs.items()
                                        if s.protection.kind.startswith("e2e")}
        self.counter_modulus: dict[str, int | None] = {n: s.protection.modulus for n, s in self._specs.items()}
        self.choices: dict[str, dict[int, str]] = {  # field -> our value table
            f: dict(enumerate(FIELD_DEFS[f].states)) for f in binding.field_message if FIELD_DEFS[f].is_state}
        self.field_message: dict[str, str] = dict(binding.field_message)
        self.groups: dict[str, tuple[str, ...]] = dict(binding.groups)
        self.absent = binding.absent
        self.inbound_messages = tuple(n for n, s in self._specs.items() if s.direction == "in")
        self.output_messages = tuple(n for n, s in self._specs.items() if s.direction == "out")
        # the section 6 weight command, when bound (our DBC, or a rig DBC that defines it)
        self.weight_message: str | None = WEIGHT_MESSAGE if WEIGHT_MESSAGE in self._specs else None
        self.monitored = (*self.inbound_messages, STEP_MESSAGE, *((WEIGHT_MESSAGE,) if self.weight_message else ()))
        self.demand_messages = tuple(dict.fromkeys(
            binding.field_message[f] for f in ("apu_enable", "apu_power_demand_w") if f in binding.field_message))
        self.tick_period_ms = self.period_ms[self.output_messages[0]]
        self.is_fd = any(s.is_fd for s in self._specs.values())
        self._spec_of_field = {s.field: s for b in self._specs.values() for s in b.signals}
        self._inbound_fields = [(f, FIELD_DEFS[f].group, m) for f, m in binding.field_message.items()
                                if FIELD_DEFS[f].inbound]
        inbound_groups = {d.group for d in FIELD_DEFS.values() if d.inbound}
        self._inbound_groups = {g: msgs for g, msgs in self.groups.items() if g in inbound_groups}
        self._fallbacks = [FIELD_DEFS[f] for f in sorted(binding.absent)
                           if FIELD_DEFS[f].inbound and (FIELD_DEFS[f].fallback_value is not None
                                                         or FIELD_DEFS[f].fallback_field is not None)]
        # our own DBC (or any map whose groups are single messages of the same names): the
        # monitor's snapshot already is the per-group view
        self._identity = not self._fallbacks and all(
            msgs == (g,) for g, msgs in self._inbound_groups.items())

    # -- tables ---------------------------------------------------------------------------
    @property
    def messages(self) -> tuple[str, ...]:
        return tuple(self._specs)

    def fields_of(self, message: str) -> tuple[str, ...]:
        return tuple(s.field for s in self._spec(message).signals)

    def signal_specs(self, message: str) -> tuple[SignalSpec, ...]:
        return self._spec(message).signals

    def spec_of_field(self, field: str) -> SignalSpec:
        return self._spec_of_field[field]

    def bound(self, message: str) -> BoundMessage:
        return self._spec(message)

    def frame_key(self, message: str) -> tuple[int, bool]:
        """(arbitration id, is_extended_id) of ``message``: how frames are told apart."""
        return self._spec(message).key

    def message_of_id(self, arbitration_id: int, is_extended_id: bool = False) -> str | None:
        spec = self._by_key.get((arbitration_id, is_extended_id))
        return spec.name if spec is not None else None

    def out_frame(self, message: str, data: bytes) -> OutFrame:
        """``data`` as a frame of ``message``: its id, 11/29-bit and classic/FD format."""
        s = self._spec(message)
        return OutFrame(s.frame_id, data, is_extended_id=s.is_extended_id, is_fd=s.is_fd,
                        bitrate_switch=s.bitrate_switch)

    def next_counter(self, message: str, counter: int) -> int:
        """The alive counter after ``counter`` for ``message`` (mod its modulus)."""
        modulus = self._spec(message).protection.modulus
        return (counter + 1) % modulus if modulus else 0

    def by_group(self, fresh: Mapping[str, bool], fields: Mapping[str, Mapping[str, float]]
                 ) -> tuple[Mapping[str, bool], Mapping[str, Mapping[str, float]]]:
        """The monitor's per-message freshness and fields as per-group ones (our logical
        messages): a group is fresh when all its rig messages are (a group the rig does not
        provide at all is fresh); absent fields read their fallback (dbc/busmap.py)."""
        if self._identity:
            return fresh, fields
        group_fresh = {g: all(fresh.get(m, False) for m in msgs) for g, msgs in self._inbound_groups.items()}
        values: dict[str, dict[str, float]] = {g: {} for g in self._inbound_groups}
        for field, group, message in self._inbound_fields:
            value = fields.get(message, _EMPTY).get(field)
            if value is not None:
                values[group][field] = value
        for d in self._fallbacks:
            if d.fallback_value is not None:
                values[d.group][d.name] = d.fallback_value
            elif d.fallback_field is not None:
                source = values[FIELD_DEFS[d.fallback_field].group].get(d.fallback_field)
                if source is not None:
                    values[d.group][d.name] = source
        return group_fresh, values

    def _spec(self, message: str) -> BoundMessage:
        try:
            return self._specs[message]
        except KeyError:
            raise ValueError(f"unknown message {message!r}; known: {sorted(self._specs)}") from None

    # -- encode ---------------------------------------------------------------------------
    def _check_fields(self, spec: BoundMessage, fields: Mapping[str, float]) -> None:
        known = {s.field for s in spec.signals}
        unknown, missing = set(fields) - known, known - set(fields)
        if unknown or missing:
            raise ValueError(f"{spec.name}: unknown fields {sorted(unknown)}, missing fields {sorted(missing)}")

    def _pack(self, spec: BoundMessage, values: dict[str, float], counter: int, crc: int | None) -> bytes:
        values.update(spec.extras)
        for name in spec.protection_signals:
            values[name] = 0
        payload = bytearray(spec.db_message.encode(values, scaling=True, padding=False, strict=False))
        spec.protection.seal(payload, counter)
        if crc is not None:
            if spec.protection.check is None:
                raise ValueError(f"{spec.name}: protection {spec.protection.kind} has no check to force")
            spec.protection.check.insert(payload, crc)
        return bytes(payload)

    def encode_report(self, message: str, fields: Mapping[str, float], counter: int) -> Encoded:
        """Encode with clamping; ``counter`` is taken mod the message's modulus. Reports clamped fields."""
        spec = self._spec(message)
        self._check_fields(spec, fields)
        values: dict[str, float] = {}
        clamped: list[str] = []
        for sig in spec.signals:
            value = fields[sig.field]
            bounded = sig.clamp(value)
            if bounded != value:
                clamped.append(sig.field)
            values[sig.name] = bounded if sig.identity else sig.to_dbc(bounded, clamp=False)
        return Encoded(self._pack(spec, values, counter, None), tuple(clamped))

    def encode(self, message: str, fields: Mapping[str, float], counter: int) -> bytes:
        """Encode with clamping (see :meth:`encode_report`); fills counter and checksum."""
        return self.encode_report(message, fields, counter).data

    def encode_raw(self, message: str, fields: Mapping[str, float], counter: int, *,
                   crc: int | None = None, clamp: bool = False) -> bytes:
        """Fault injection: encode WITHOUT clamping and optionally with a forced check value.

        Values outside the physical range but inside the raw field are encoded as given;
        a value that does not fit the raw field (or a state with no rig value) raises.
        """
        spec = self._spec(message)
        self._check_fields(spec, fields)
        values = {sig.name: sig.to_dbc(fields[sig.field], clamp=clamp) for sig in spec.signals}
        return self._pack(spec, values, counter, crc)

    def crc_ok(self, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> bool:
        """True for a frame of one of the map's messages with its length and protection
        (E2E CRC, checksum) right: the first checks of :meth:`decode` at a fraction of its
        cost (flood triage). A message protected by a counter only, or nothing, passes."""
        spec = self._by_key.get((arbitration_id, is_extended_id))
        return spec is not None and len(data) == spec.length and spec.protection.verify(bytes(data))

    # -- decode ---------------------------------------------------------------------------
    def decode(self, arbitration_id: int, data: bytes | bytearray | memoryview,
               is_extended_id: bool = False) -> Decoded:
        """Decode one frame; never raises. Unknown ids are rejected by one dict lookup."""
        spec = self._by_key.get((arbitration_id, is_extended_id))
        if spec is None:
            return Decoded(False, None, _EMPTY, None, FrameError.UNKNOWN_ID, arbitration_id)
        payload = bytes(data)
        name = spec.name
        if len(payload) != spec.length:
            size = f"{len(payload)} bytes"
            return Decoded(False, name, _EMPTY, None, FrameError.BAD_LENGTH, arbitration_id, size)
        protection = spec.protection
        if not protection.verify(payload):
            return Decoded(False, name, _EMPTY, None, FrameError.BAD_CRC, arbitration_id)
        counter = protection.counter_of(payload)
        try:
            raw = spec.db_message.decode(payload, decode_choices=False, scaling=True)
        except Exception as exc:  # decode must never raise
            return Decoded(False, name, _EMPTY, counter, FrameError.DECODE_ERROR, arbitration_id, str(exc))
        fields: dict[str, float] = {}
        bad: list[str] = []
        for sig in spec.signals:
            phys = raw[sig.name]
            tolerance = 0.5 * sig.dbc_scale
            value = phys if sig.identity else sig.from_dbc(phys)
            if value is None:
                bad.append(sig.field)
                value = float(phys)
            fields[sig.field] = value
            if (phys < sig.dbc_minimum - tolerance or phys > sig.dbc_maximum + tolerance) and sig.field not in bad:
                bad.append(sig.field)
        if bad:
            detail = ",".join(bad)
            return Decoded(False, name, fields, counter, FrameError.OUT_OF_RANGE, arbitration_id, detail)
        return Decoded(True, name, fields, counter, None, arbitration_id)


def next_counter(counter: int) -> int:
    """The alive counter after ``counter`` for our own DBC (profile 2: mod 16)."""
    return (counter + 1) % COUNTER_MODULO


# Measured here: cantools loads a 2 MB DBC (5,013 messages) in 3.7 s, and a 40 MB one was
# still parsing after 180 s (issue 12). A vehicle bus needs far less than 8 MB; the limit
# keeps start-up bounded and a wrong file from hanging it.
MAX_DBC_BYTES = 8_000_000


def load_dbc(paths: Sequence[str | os.PathLike[str]]) -> dict[str, DbcMessage]:
    """Every message of the DBC files (strict), by name; DbcError naming the file on failure,
    or when two files define one message name or one (id, 11/29-bit) pair."""
    messages: dict[str, DbcMessage] = {}
    keys: dict[tuple[int, bool], str] = {}
    for path in paths:
        p = Path(path)
        for msg in _load_file(p).messages:
            other = messages.get(msg.name)
            if other is not None:
                raise DbcError(p, f"also defined in {other.path}", msg.name)
            key = (msg.frame_id, bool(msg.is_extended_frame))
            if key in keys and keys[key] != msg.name:
                raise DbcError(p, f"id {msg.frame_id:#x} is also {keys[key]}'s", msg.name)
            keys[key] = msg.name
            messages[msg.name] = DbcMessage(msg, str(p))
    return messages


@lru_cache(maxsize=16)
def _parse(path: Path, content: bytes) -> Any:
    # keyed by content, not mtime (coarse on some file systems): a rewritten file is reparsed
    return cantools.database.load_file(path, database_format="dbc", strict=True)


def _load_file(path: Path) -> Any:
    if not path.is_file():
        raise DbcError(path, "no such file")
    size = path.stat().st_size
    if size > MAX_DBC_BYTES:
        raise DbcError(path, f"{size / 1e6:.1f} MB is larger than the {MAX_DBC_BYTES / 1e6:.0f} MB a vehicle "
                       "DBC needs (cantools would parse it for minutes); keep only the bus the rig uses")
    try:
        return _parse(path, path.read_bytes())
    except Exception as exc:  # any parse failure: one line
        raise DbcError(path, f"cannot load: {' '.join(str(exc).split())}") from exc


def load_codec(path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]] | None = None,
               bus_map: BusMap | None = None) -> VehicleCodec:
    """Load DBC file(s) and bind a bus map to them; raises DbcError (BusMapError) in one line.

    ``path``: one DBC or several (one database); default: the files the map names, else our
    own ``dbc/lotus_414e.dbc``. ``bus_map``: default :data:`DEFAULT_BUS_MAP` (our DBC's names).
    """
    bus_map = bus_map or DEFAULT_BUS_MAP
    if path is None:
        paths = [Path(p) for p in bus_map.dbc] or [DEFAULT_DBC_PATH]
    elif isinstance(path, str | os.PathLike):
        paths = [Path(path)]
    else:
        paths = [Path(p) for p in path]
    messages = load_dbc(paths)
    ours = load_dbc([DEFAULT_DBC_PATH]) if STEP_MESSAGE not in messages or WEIGHT_MESSAGE not in messages else {}
    step = messages.get(STEP_MESSAGE) or ours[STEP_MESSAGE]
    command = messages.get(WEIGHT_MESSAGE) or ours[WEIGHT_MESSAGE]
    return VehicleCodec(bind(bus_map, messages, step, command), paths)
