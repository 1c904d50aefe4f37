"""Zenoh settings: the project's safe defaults, a config file, and command-line overrides.

Precedence, highest first (as zenoh's own examples do it):
  1. command line: ``--connect``, ``--listen``, ``--zenoh-mode``;
  2. a JSON5 config file: ``--zenoh-config FILE`` or else the ``ZENOH_CONFIG`` environment
     variable (the command-line file wins over the environment's);
  3. the defaults below, which fill every key the file leaves at zenoh's built-in value.

Defaults: peer mode; listen on ``tcp/127.0.0.1:<rig port>`` (the first process of the rig
on the host takes it, the others fail that one bind silently) and on an ephemeral loopback
port; connect to ``tcp/127.0.0.1:<rig port>``. Peers then find one another through gossip
over that first link. The rig port is derived from the rig name (:func:`rig_port`), and the
rig name defaults to ``$HIL_RIG`` or ``rig-<user>`` (:func:`default_rig`), so two people on
one host who keep the defaults never meet (docs/TELEMETRY.md, "Shared hosts"); without a
rig (``hil router``) the port is 7447.
Multicast scouting is always switched off, whatever the file says: these rigs never scout
by multicast (shared NOTES.md section 4); reach other machines with ``--connect`` to a router.

:class:`TelemetrySettings` is the ``[telemetry]`` section of the one config system
(runtime/config.py; layered by gateway/app/config.py): the rig name, whether to publish, and
the four zenoh settings above, each a field with its meaning and its check. The flags are the
same as ``--set telemetry.<key>=...``; :meth:`TelemetrySettings.zenoh` gives ZenohSettings.
No key of it can switch multicast on: an endpoint on a multicast address is rejected, and the
app rejects any ``telemetry.*multicast*``/``*scouting*`` key by name.
"""

from __future__ import annotations

import argparse
import getpass
import ipaddress
import json
import os
import re
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from runtime.config import ConfigError, setting, validate
from runtime.telemetry.registry import check_rig

if TYPE_CHECKING:
    import zenoh

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
DEFAULT_LISTEN = (DEFAULT_ENDPOINT, "tcp/127.0.0.1:0")
DEFAULT_CONNECT = (DEFAULT_ENDPOINT,)
ZENOH_MODES = ("peer", "client", "router")
ENV_CONFIG = "ZENOH_CONFIG"
ENV_RIG = "HIL_RIG"
# Rig ports: RIG_PORT_BASE + crc32(rig) % RIG_PORT_SPAN, i.e. 20000..29999: above the
# registered services a rig PC is likely to run, below Linux's ephemeral range (32768-).
RIG_PORT_BASE = 20000
RIG_PORT_SPAN = 10000
_USER_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")
_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
# Shapes of zenoh 1.10's error text (seen on these machines): serde's
# 'Message { msg: "...", location: Some(Location { line: 2, column: 36 }) }', pest's
# ' --> 3:26 | ... | = expected boolean or null', Str("unknown key"), and after each a Rust
# source location ' at /root/.cargo/.../zenoh-config/src/lib.rs:1486.' that means nothing to a user.
_RUST_SOURCE = re.compile(r"\s+at\s+\S+?\.rs:\d+(?::\d+)?\.?")
_SERDE_MESSAGE = re.compile(r'Message \{ msg: "((?:[^"\\]|\\.)*)", location: '
                            r"(?:Some\(Location \{ line: (\d+), column: (\d+) \}\)|None) \}")
_PEST_MESSAGE = re.compile(r"-->\s*(\d+):(\d+).*?=\s*(.+)$", re.S)
_QUOTED = re.compile(r'^(?:Str|Json5Err)\("?(.*?)"?\)$')


class TelemetryConfigError(ValueError):
    """A zenoh setting that cannot work; the message names the file, key and value."""


@dataclass(frozen=True)
class ZenohSettings:
    """What the user asked for; :func:`zenoh_config` turns it into a ``zenoh.Config``.

    ``connect``/``listen`` empty means "not given on the command line".
    """

    config_file: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str | None = None
    extra: tuple[tuple[str, str], ...] = field(default=())  # (key, JSON5 value), applied last

    @staticmethod
    def loopback(listen_port: int | None = None, connect_ports: Sequence[int] = ()) -> ZenohSettings:
        """Peer on loopback only, with explicit ports (tests and single-host demos)."""
        listen = (f"tcp/127.0.0.1:{listen_port}",) if listen_port is not None else ("tcp/127.0.0.1:0",)
        return ZenohSettings(
            mode="peer",
            listen=listen,
            connect=tuple(f"tcp/127.0.0.1:{p}" for p in connect_ports),
        )


def check_endpoint(endpoint: str) -> None:
    """ValueError unless ``endpoint`` looks like PROTOCOL/ADDRESS with a known protocol and no
    multicast address (multicast never leaves these machines: NOTES.md section 4)."""
    proto, sep, address = endpoint.partition("/")
    if not sep or proto not in _PROTOCOLS or not address:
        raise ValueError(f"endpoint {endpoint!r} must look like tcp/HOST:PORT (protocols: {', '.join(_PROTOCOLS)})")
    host = address.split("#", 1)[0].split("?", 1)[0].rsplit(":", 1)[0].strip("[]")
    try:
        multicast = ipaddress.ip_address(host).is_multicast
    except ValueError:  # a host name: resolved by zenoh, cannot be a multicast literal here
        multicast = False
    if multicast:
        raise ValueError(f"endpoint {endpoint!r} is a multicast address; multicast is never used on these rigs")


def _check_rig_setting(rig: str) -> None:
    if rig:  # "": $HIL_RIG or rig-<user>, decided at start-up
        check_rig(rig)


@dataclass(frozen=True)
class TelemetrySettings:
    """The ``[telemetry]`` section: where a process publishes (``hil gateway``/``emulator``/
    ``demo``) or records from (``hil record``, which takes its rig filter from ``[recorder]``)."""

    rig: str = setting("", doc="rig name, the key prefix hil/<rig>/; it also picks the default zenoh port; "
                       "empty: $HIL_RIG or rig-<user> (flag --rig)", rule=_check_rig_setting)
    publish: str = setting("zenoh", choices=("zenoh", "off"),
                           doc="publish telemetry over zenoh, or not at all (flag --telemetry)")
    zenoh_config: str = setting("", doc="zenoh JSON5 config file; empty: $ZENOH_CONFIG if set, else "
                                "the defaults (flag --zenoh-config); multicast scouting stays off whatever it says")
    zenoh_mode: str = setting("", choices=("", *ZENOH_MODES),
                              doc="zenoh mode; empty: the zenoh config file's, else peer (flag --zenoh-mode)")
    connect: tuple[str, ...] = setting((), doc="endpoints to connect to, e.g. [\"tcp/127.0.0.1:7447\"]; "
                                       "empty: tcp/127.0.0.1:<rig port> (flag --connect, repeatable)",
                                       rule=check_endpoint)
    listen: tuple[str, ...] = setting((), doc="endpoints to listen on; empty: tcp/127.0.0.1:<rig port> and "
                                      "tcp/127.0.0.1:0 (flag --listen, repeatable)", rule=check_endpoint)

    def __post_init__(self) -> None:
        validate(self, "telemetry", TelemetrySectionError)

    def zenoh(self) -> ZenohSettings:
        """The ZenohSettings these ask for (empty values: not given)."""
        return ZenohSettings(config_file=self.zenoh_config or None, connect=self.connect, listen=self.listen,
                             mode=self.zenoh_mode or None)

    def rig_name(self, environ: Mapping[str, str] | None = None) -> str:
        """The rig in force: ``rig``, else :func:`default_rig`."""
        return self.rig or default_rig(environ)


class TelemetrySectionError(ConfigError, TelemetryConfigError):
    """A ``[telemetry]`` setting out of its range or shape (names its source when it has one)."""


def default_rig(environ: Mapping[str, str] | None = None) -> str:
    """``$HIL_RIG`` if set, else ``rig-<user>`` (user from $USER, $LOGNAME or the uid)."""
    env = os.environ if environ is None else environ
    if env.get(ENV_RIG):
        return env[ENV_RIG]
    user = env.get("USER") or env.get("LOGNAME")
    if not user:
        try:
            user = getpass.getuser()
        except Exception:  # no passwd entry (containers)
            user = f"uid{os.getuid()}"
    return "rig-" + (_USER_UNSAFE.sub("_", user).strip("_.-")[:40] or f"uid{os.getuid()}")


def rig_port(rig: str | None) -> int:
    """The default loopback port of ``rig``'s processes (7447 without a rig)."""
    if rig is None:
        return DEFAULT_PORT
    return RIG_PORT_BASE + zlib.crc32(rig.encode()) % RIG_PORT_SPAN


def _check_endpoint(endpoint: str, where: str) -> str:
    try:
        check_endpoint(endpoint)
    except ValueError as exc:
        raise TelemetryConfigError(f"{where}: {exc}") from None
    return endpoint


def zenoh_error(exc: BaseException) -> tuple[str, tuple[int, int] | None]:
    """zenoh's error text as ``(one-line message, (line, column) or None)``, without the Rust
    source paths and debug wrappers it carries."""
    text = _RUST_SOURCE.sub("", str(exc))
    position: tuple[int, int] | None = None
    serde = _SERDE_MESSAGE.search(text)
    if serde is not None:
        text = serde.group(1).replace('\\"', '"').replace("\\n", "\n")
        text = _RUST_SOURCE.sub("", text)
        if serde.group(2):
            position = (int(serde.group(2)), int(serde.group(3)))
    pest = _PEST_MESSAGE.search(text)
    if pest is not None:  # the parser's own position is the precise one
        position = (int(pest.group(1)), int(pest.group(2)))
        text = pest.group(3)
    text = " ".join(text.split()).removeprefix("JSON error: ").rstrip(".")
    quoted = _QUOTED.match(text)
    if quoted is not None:
        text = quoted.group(1)
    return text or type(exc).__name__, position


def resolve_file(settings: ZenohSettings, environ: Mapping[str, str] | None = None) -> str | None:
    """The config file in force: ``--zenoh-config`` else ``$ZENOH_CONFIG`` else None."""
    env = os.environ if environ is None else environ
    return settings.config_file or env.get(ENV_CONFIG) or None


def get_value(config: zenoh.Config, key: str) -> Any:
    """A config key as a Python value (``Config.get_json`` returns JSON text)."""
    return json.loads(config.get_json(key))


def _set(config: zenoh.Config, key: str, value: Any, where: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as exc:  # zenoh.ZError, kept generic so zenoh stays a lazy import
        raise TelemetryConfigError(f"{where}: cannot set {key}={value!r}: {zenoh_error(exc)[0]}") from exc


def load_file(path: str) -> zenoh.Config:
    """``zenoh.Config.from_file(path)``; TelemetryConfigError naming the file and, for a
    syntax or type error, the line and column (``zenoh config FILE:LINE:COLUMN: ...``)."""
    import zenoh

    where = f"zenoh config {path}"
    if os.path.isdir(path):
        raise TelemetryConfigError(f"{where}: is a directory, not a config file")
    if not os.path.isfile(path):
        raise TelemetryConfigError(f"{where}: no such file")
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise TelemetryConfigError(f"{where}: cannot read: {exc.strerror or exc}") from None
    try:
        return zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh.ZError
        message, position = zenoh_error(exc)
        if "valid UTF-8" in message:
            message = "not a text file (not UTF-8); zenoh config files are JSON5"
        elif message == "Empty config file":
            message = "the file is empty"
        at = f":{position[0]}:{position[1]}" if position is not None else ""
        raise TelemetryConfigError(f"{where}{at}: {message}") from None


def zenoh_config(settings: ZenohSettings, environ: Mapping[str, str] | None = None,
                 rig: str | None = None) -> zenoh.Config:
    """Build the ``zenoh.Config`` for ``settings`` (see the module docstring for precedence).

    ``rig`` picks the default port (:func:`rig_port`); None keeps 7447 (routers, tools).

    Raises TelemetryConfigError for an unreadable file, a bad endpoint or a bad mode, and
    ImportError if zenoh is not installed.
    """
    import zenoh

    path = resolve_file(settings, environ)
    builtin = zenoh.Config()
    if path is not None:
        where = f"zenoh config {path}"
        config = load_file(path)
    else:
        where = "zenoh defaults"
        config = zenoh.Config()

    def untouched(key: str) -> bool:
        return bool(get_value(config, key) == get_value(builtin, key))

    # 3. defaults wherever the file left zenoh's built-in value
    default_endpoint = f"tcp/127.0.0.1:{rig_port(rig)}"
    default_connect = [default_endpoint]
    if untouched("mode"):
        _set(config, "mode", "peer", where)
    if untouched("listen/endpoints"):
        _set(config, "listen/endpoints", [default_endpoint, "tcp/127.0.0.1:0"], where)
        _set(config, "listen/exit_on_failure", False, where)
    if untouched("connect/endpoints"):
        _set(config, "connect/endpoints", default_connect, where)
    # policy, not a default: never multicast on these machines
    _set(config, "scouting/multicast/enabled", False, where)

    # 1. command line
    if settings.mode is not None:
        if settings.mode not in ZENOH_MODES:
            raise TelemetryConfigError(f"--zenoh-mode {settings.mode!r}: expected one of {', '.join(ZENOH_MODES)}")
        _set(config, "mode", settings.mode, "--zenoh-mode")
    if settings.listen:
        endpoints = [_check_endpoint(e, "--listen") for e in settings.listen]
        _set(config, "listen/endpoints", endpoints, "--listen")
    if settings.connect:
        endpoints = [_check_endpoint(e, "--connect") for e in settings.connect]
        _set(config, "connect/endpoints", endpoints, "--connect")
    # a router is the rendezvous itself: it must not dial the default endpoint it listens on
    if get_value(config, "mode") == "router" and not settings.connect and \
            get_value(config, "connect/endpoints") == default_connect:
        _set(config, "connect/endpoints", [], where)
    for key, value in settings.extra:
        try:
            config.insert_json5(key, value)
        except Exception as exc:
            raise TelemetryConfigError(f"zenoh setting {key}={value}: {zenoh_error(exc)[0]}") from None
    return config


def open_session(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open(config)``; TelemetryConfigError saying what could not be reached or bound
    (a client with no router at its ``connect`` endpoints, a listen port that is taken)."""
    import zenoh

    try:
        return zenoh.open(config)
    except Exception as exc:  # zenoh.ZError
        mode = get_value(config, "mode")
        raise TelemetryConfigError(f"cannot open the zenoh session (mode {mode}): {zenoh_error(exc)[0]}") from None


def describe(config: zenoh.Config) -> dict[str, Any]:
    """The few resolved keys worth showing in a status reply or a recording."""
    keys = ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled")
    out: dict[str, Any] = {}
    for key in keys:
        try:
            out[key] = get_value(config, key)
        except Exception:  # a key missing in this zenoh version
            out[key] = None
    return out


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, router: bool = False) -> None:
    """Add ``--zenoh-config``, ``--connect``, ``--listen``, ``--zenoh-mode`` (zenoh's example names).

    ``router=True`` (``hil router``): the help gives the router's own defaults, and
    ``--zenoh-mode`` accepts only ``router``.
    """
    group = parser.add_argument_group("zenoh")
    group.add_argument("--zenoh-config", metavar="FILE.json5", default=None,
                       help=f"zenoh config file (default: ${ENV_CONFIG} if set)"
                       + ("; its listen endpoints replace the default, its mode is overridden" if router else ""))
    if router:
        group.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                           help="another router to connect to, repeatable (default: none)")
        group.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                           help=f"endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT})")
        group.add_argument("--zenoh-mode", choices=("router",), default=None,
                           help="always router (the option exists for scripts that pass it)")
        return
    group.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                       help="endpoint to connect to, repeatable (default tcp/127.0.0.1:<rig port>,"
                       " the port derived from the rig name)")
    group.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                       help="endpoint to listen on, repeatable (default tcp/127.0.0.1:<rig port>"
                       " and tcp/127.0.0.1:0)")
    group.add_argument("--zenoh-mode", choices=ZENOH_MODES, default=None, help="zenoh mode (default peer)")


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """ZenohSettings from a namespace filled by :func:`add_zenoh_arguments`."""
    return ZenohSettings(
        config_file=getattr(args, "zenoh_config", None),
        connect=tuple(getattr(args, "connect", None) or ()),
        listen=tuple(getattr(args, "listen", None) or ()),
        mode=getattr(args, "zenoh_mode", None),
    )
