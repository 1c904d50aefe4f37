"""The chaos run's two hostile peers, each a short-lived process (``chaos_run.py`` starts them).

    chaos_inject.py flood  --group G --port P --rate-hz 10000 --duration-s 2 --seed N
    chaos_inject.py poison --zenoh-port Z --rig R --samples 400 --duration-s 2 --seed N

``flood``: frames on the udp_multicast bus at ``--rate-hz`` (paced: every 1 ms what is due), half of
them random (any 11-bit id but the gateway's own two, 0-8 random bytes), half CRC-valid
garbage on the emulator's ids (SIM_Step included): random bytes 1..7 with byte 0 set so the
E2E check passes, a random alive counter. The gateway's own ids (EMS_ApuDemand, EMS_Status)
are left out on purpose: the chaos judge reads the gateway's demand from the bus, and a
forged demand frame would attack the emulator, not the gateway (docs/FAULTS.md, chaos run).

``poison``: a zenoh peer (loopback, multicast scouting off: the project's own settings)
connected to the recorder, putting garbage on the rig's keys: JSON nested deeper than any
limit, out-of-range times (1e300 s, 2**70 ns), NaN, non-JSON bytes, oversized payloads,
wrong types, unknown keys. Prints one JSON line with what was sent.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from dbc.codec import load_codec  # noqa: E402

CODEC = load_codec()
IDS = CODEC.frame_ids
GATEWAY_TX = frozenset({IDS["EMS_ApuDemand"], IDS["EMS_Status"]})
EMULATOR_TX = tuple(IDS[m] for m in ("SIM_Step", "BMS_PackStatus", "BMS_CellStatus", "APU_Status", "VCU_Vehicle"))
RANDOM_IDS = tuple(i for i in range(0x800) if i not in GATEWAY_TX)
POOL_FRAMES = 4096  # frames built before the flood starts, sent round-robin


def crc_valid_garbage(rng: random.Random, arbitration_id: int) -> bytes:
    """8 random bytes with a random alive counter and byte 0 chosen so the E2E CRC passes."""
    body = bytearray(rng.randbytes(8))
    for crc in range(256):
        body[0] = crc
        if CODEC.crc_ok(arbitration_id, bytes(body)):
            return bytes(body)
    raise RuntimeError(f"no CRC byte makes frame {arbitration_id:#x} valid")  # cannot happen for CRC-8


def flood_pool(rng: random.Random, n: int = POOL_FRAMES) -> list[tuple[int, bytes]]:
    """Half random frames, half CRC-valid garbage on the emulator's ids, interleaved."""
    pool: list[tuple[int, bytes]] = []
    for i in range(n):
        if i % 2:
            arbitration_id = rng.choice(EMULATOR_TX)
            pool.append((arbitration_id, crc_valid_garbage(rng, arbitration_id)))
        else:
            pool.append((rng.choice(RANDOM_IDS), rng.randbytes(rng.randint(0, 8))))
    return pool


def run_flood(args: argparse.Namespace) -> int:
    import can

    rng = random.Random(args.seed)
    pool = [can.Message(arbitration_id=a, data=d, is_extended_id=False) for a, d in flood_pool(rng)]
    bus = can.Bus(interface="udp_multicast", channel=args.group, port=args.port, hop_limit=0)
    sent = errors = 0
    t0 = time.monotonic()
    t0_ns = time.time_ns()
    try:
        while (elapsed := time.monotonic() - t0) < args.duration_s:
            due = int(elapsed * args.rate_hz)  # paced: whatever is due now, then a 1 ms nap
            while sent + errors < due:
                try:
                    bus.send(pool[(sent + errors) % len(pool)])
                    sent += 1
                except can.CanError:
                    errors += 1
            time.sleep(0.001)
    finally:
        t1_ns = time.time_ns()
        bus.shutdown()
    elapsed = time.monotonic() - t0
    print(json.dumps({"t0_ns": t0_ns, "t1_ns": t1_ns, "sent": sent, "send_errors": errors, "elapsed_s": round(elapsed, 3),
                      "rate_hz": round(sent / elapsed, 1) if elapsed else 0.0}), flush=True)
    return 0


def poison_payloads(rng: random.Random) -> list[bytes]:
    """Garbage of every kind the recorder's validator names (runtime/telemetry/validate.py)."""
    return [
        b"[" * 200_000 + b"]" * 200_000,
        b"[" * 50_000 + b"]" * 50_000,
        b'{"a":' * 5_000 + b"1" + b"}" * 5_000,
        json.dumps({"sim_time_s": 1e300, "t_ns": 1, "step": 1}).encode(),
        json.dumps({"sim_time_s": 1.0, "t_ns": 2**70, "step": 1}).encode(),
        b'{"sim_time_s": NaN, "t_ns": 1}',
        b'{"sim_time_s": -Infinity}',
        b'{"t_ns": -1}',
        b"\xff\xfe not utf-8",
        b"{",
        b'{"x": ' + b"9" * 5000 + b"}",
        b"[1, 2, 3]",
        json.dumps({"x": 2**64}).encode(),
        json.dumps({"sim_time_s": "soon", "step": [1]}).encode(),
        b" " * 2_000_000,
        rng.randbytes(64),
        rng.randbytes(4096),
    ]


def run_poison(args: argparse.Namespace) -> int:
    import zenoh

    from runtime.telemetry.registry import key_for
    from runtime.telemetry.settings import ZenohSettings, open_session, zenoh_config

    rng = random.Random(args.seed)
    payloads = poison_payloads(rng)
    keys = [key_for(args.rig, s) for s in ("gateway/ems", "emulator/plant", "gateway/event", "emulator/event",
                                           "gateway/config", "emulator/config", "nonsense", "gateway/ems/x")]
    config = zenoh_config(ZenohSettings.loopback(connect_ports=(args.zenoh_port,)))
    session = open_session(config)
    sent = 0
    try:
        time.sleep(0.5)  # the link to the recorder is up before the first put
        pause_s = args.duration_s / max(1, args.samples)
        t0_ns = time.time_ns()
        for i in range(args.samples):
            payload = payloads[i % len(payloads)] if i < len(payloads) else rng.choice(payloads)
            session.put(rng.choice(keys), payload, congestion_control=zenoh.CongestionControl.BLOCK)
            sent += 1
            time.sleep(pause_s)
        t1_ns = time.time_ns()
        time.sleep(0.5)
    finally:
        session.close()
    print(json.dumps({"t0_ns": t0_ns, "t1_ns": t1_ns, "sent": sent, "kinds": len(payloads), "keys": len(keys)}), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    f = sub.add_parser("flood")
    f.add_argument("--group", required=True)
    f.add_argument("--port", type=int, required=True)
    f.add_argument("--rate-hz", type=float, default=10_000.0)
    f.add_argument("--duration-s", type=float, default=2.0)
    f.add_argument("--seed", type=int, default=0)
    z = sub.add_parser("poison")
    z.add_argument("--zenoh-port", type=int, required=True)
    z.add_argument("--rig", required=True)
    z.add_argument("--samples", type=int, default=400)
    z.add_argument("--duration-s", type=float, default=2.0)
    z.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    return run_flood(args) if args.what == "flood" else run_poison(args)


if __name__ == "__main__":
    sys.exit(main())
