"""The real-time lane: ``hil record``, ``hil gateway`` and ``hil emulator`` as separate
processes in real time on python-can's ``udp_multicast`` bus; no vcan, no root needed.

    rt_lane.py OUT_DIR [--duration-s 70] [--cycle wltc] [--soc-start 0.40] [--netns auto|on|off]

Only RUNS the processes and leaves files in OUT_DIR (``rt_checks.py`` judges them):
``lane.json`` (what ran, where, exit codes, times), ``gateway.log`` / ``emulator.log`` (each
process's own CAN log, candump format with Tx/Rx), ``run.rrd`` (the recording), and the
``.out`` of each process (its stdout and stderr).

Where (``--netns auto``): in a private network namespace when this user may make one
(``unshare -n``, as root, with multicast on ``lo`` and a route for 239.0.0.0/8 there,
../shared/NOTES.md section 9): nothing reaches or comes from the host's network. Otherwise
on the host's loopback: a random group in 239.0.0.0/8 and a random port, with python-can's
``hop_limit=0`` (IP TTL 0: Linux loops the datagrams back to this host's sockets and sends
none out of any interface) -- two lanes or people on one host do not meet by chance.
Zenoh: the recorder listens on a loopback port, the others connect to it; multicast
scouting is off in the project's defaults (runtime/telemetry/settings.py).

Order: the recorder (until it listens), the gateway (until it runs: STARTUP, safe demand at
10 Hz), then the emulator for ``--duration-s`` s of real time (it stops itself); then SIGTERM
to the gateway and to the recorder, each awaited.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

REPO = Path(__file__).resolve().parents[2]
STARTUP_TIMEOUT_S = 180.0  # a process start (imports, numba cache) on a loaded CI machine
STOP_TIMEOUT_S = 60.0
INSIDE_EXIT_NO_NETNS = 3  # the namespace opened but could not be set up


def hil_command() -> list[str]:
    beside = Path(sys.executable).parent / "hil"
    return [str(beside)] if beside.exists() else [sys.executable, "-m", "gateway.app.cli"]


def tcp_listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Lane:
    """The processes of one run, their output files and a timeline of what happened."""

    def __init__(self, out: Path, info: dict[str, Any]) -> None:
        self.out = out
        self.info = info
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.files: dict[str, IO[bytes]] = {}
        self.events: list[tuple[float, str]] = []

    def event(self, text: str) -> None:
        self.events.append((time.time(), text))
        print(f"rt-lane: {text}", flush=True)

    def start(self, name: str, args: Sequence[str]) -> None:
        out = open(self.out / f"{name}.out", "wb")
        self.files[name] = out
        env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", PYTHONUNBUFFERED="1")
        self.procs[name] = subprocess.Popen(list(args), stdout=out, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, cwd=REPO, env=env,
                                            start_new_session=True)
        self.event(f"start {name} pid {self.procs[name].pid}: {' '.join(args)}")

    def output(self, name: str) -> str:
        path = self.out / f"{name}.out"
        return path.read_text(errors="replace") if path.is_file() else ""

    def wait_until(self, what: str, ready: Any, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not ready():
            for name, proc in self.procs.items():
                if proc.poll() is not None and name not in self.info["rc"]:
                    self.info["rc"][name] = proc.returncode
                    raise RuntimeError(f"{name} exited ({proc.returncode}) while waiting for {what}; "
                                       f"last output: {self.output(name)[-600:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.1)
        self.event(f"ready: {what}")

    def stop(self, name: str, sig: int | None, timeout_s: float = STOP_TIMEOUT_S) -> None:
        proc = self.procs[name]
        if sig is not None and proc.poll() is None:
            self.event(f"signal {name} {signal.Signals(sig).name}")
            proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
            self.event(f"{name} did not stop within {timeout_s:.0f} s: killed")
            self.info["rc"][name] = "killed"
        else:
            self.info["rc"].setdefault(name, proc.returncode)
            self.event(f"exit {name} rc={proc.returncode}")

    def cleanup(self) -> None:
        for name, proc in self.procs.items():
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
                self.info["rc"].setdefault(name, "killed")
                self.event(f"cleanup: killed {name}")
        for f in self.files.values():
            f.close()


def run_processes(out: Path, info: dict[str, Any]) -> int:
    """Run recorder, gateway and emulator; write lane.json. 0 when all ran to the end."""
    hil = hil_command()
    lane = Lane(out, info)
    bus = ["--interface", "udp_multicast", "--channel", info["group"],
           "--bus-kwargs", f"port={info['udp_port']}", "hop_limit=0"]
    zport = info["zenoh_port"]
    zenoh = ["--connect", f"tcp/127.0.0.1:{zport}", "--listen", "tcp/127.0.0.1:0"]
    rig = ["--rig", info["rig"]]
    status = 1
    try:
        lane.start("recorder", [*hil, "record", str(out / "run.rrd"), *rig, "--listen",
                                f"tcp/127.0.0.1:{zport}", "--flush-s", "1", "--quiet"])
        lane.wait_until(f"recorder listening on tcp/127.0.0.1:{zport}", lambda: tcp_listening(zport),
                        STARTUP_TIMEOUT_S)
        lane.start("gateway", [*hil, "gateway", *bus, *rig, *zenoh, "--log", str(out / "gateway.log")])
        lane.wait_until("gateway ticking", lambda: "gateway running" in lane.output("gateway"),
                        STARTUP_TIMEOUT_S)
        lane.start("emulator", [*hil, "emulator", *bus, *rig, *zenoh, "--cycle", info["cycle"],
                                "--soc-start", str(info["soc_start"]), "--duration-s",
                                str(info["duration_s"]), "--log", str(out / "emulator.log")])
        lane.wait_until("emulator stepping", lambda: "emulator running" in lane.output("emulator"),
                        STARTUP_TIMEOUT_S)
        lane.stop("emulator", None, info["duration_s"] + STARTUP_TIMEOUT_S)
        time.sleep(0.5)
        lane.stop("gateway", signal.SIGTERM)
        time.sleep(1.0)  # the last telemetry reaches the recorder
        lane.stop("recorder", signal.SIGTERM)
        status = 0
    except RuntimeError as exc:
        lane.event(f"FAIL {exc}")
        info["failure"] = str(exc)
    finally:
        lane.cleanup()
        info["events"] = lane.events
        (out / "lane.json").write_text(json.dumps(info, indent=1) + "\n")
    return status


def setup_namespace() -> str | None:
    """Inside a fresh network namespace: lo up with multicast and a 239/8 route; None or why not."""
    for cmd in (["ip", "link", "set", "lo", "up"], ["ip", "link", "set", "lo", "multicast", "on"],
                ["ip", "route", "add", "239.0.0.0/8", "dev", "lo"]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            return f"{' '.join(cmd)}: {proc.stderr.strip() or proc.returncode}"
    return None


def enter_namespace(info_path: Path) -> dict[str, Any] | int:
    """Inside the namespace the outer call made: the run's info (``info_path``) with a zenoh
    port free in it, or INSIDE_EXIT_NO_NETNS with the reason written back to ``info_path``."""
    info: dict[str, Any] = json.loads(info_path.read_text())
    why = setup_namespace()
    if why is not None:
        info["netns_error"] = why
        info_path.write_text(json.dumps(info, indent=1) + "\n")
        return INSIDE_EXIT_NO_NETNS
    info["zenoh_port"] = free_tcp_port()
    return info


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path)
    p.add_argument("--duration-s", type=float, default=70.0)
    p.add_argument("--cycle", default="wltc")
    p.add_argument("--soc-start", type=float, default=0.40)
    p.add_argument("--rig", default="rtlane")
    p.add_argument("--netns", choices=("auto", "on", "off"), default="auto")
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    out: Path = args.out.resolve()
    if args.inside:  # the orchestrator, inside the namespace made by the outer call
        inside = enter_namespace(out / "lane.json")
        return inside if isinstance(inside, int) else run_processes(out, inside)

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    rnd = random.SystemRandom()
    info: dict[str, Any] = {
        "duration_s": args.duration_s, "cycle": args.cycle, "soc_start": args.soc_start,
        "rig": args.rig, "group": f"239.{rnd.randint(1, 254)}.{rnd.randint(0, 255)}.{rnd.randint(1, 254)}",
        "udp_port": rnd.randint(20000, 39999), "rc": {}, "dt_s": 0.1,
    }
    where = "host"
    if args.netns != "off" and shutil.which("unshare") and shutil.which("ip"):
        info["where"] = "netns"
        (out / "lane.json").write_text(json.dumps(info, indent=1) + "\n")
        # as root a network namespace; otherwise a user namespace too (where the kernel allows it)
        unshare = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-r", "-n"]
        cmd = [*unshare, sys.executable, str(Path(__file__).resolve()), str(out), "--inside"]
        proc = subprocess.run(cmd, cwd=REPO)
        if proc.returncode != INSIDE_EXIT_NO_NETNS and (out / "lane.json").is_file() \
                and "events" in json.loads((out / "lane.json").read_text()):
            return proc.returncode
        info = json.loads((out / "lane.json").read_text()) if (out / "lane.json").is_file() else info
        if args.netns == "on":
            print(f"rt-lane: error: no private network namespace: {info.get('netns_error', proc.returncode)}",
                  file=sys.stderr)
            return 2
        print(f"rt-lane: no private network namespace ({info.get('netns_error', 'unshare failed')}); "
              "using host loopback multicast", flush=True)
        info["netns_error"] = info.get("netns_error", f"unshare exit {proc.returncode}")
    info["where"] = where
    info["zenoh_port"] = free_tcp_port()
    return run_processes(out, info)


if __name__ == "__main__":
    sys.exit(main())
