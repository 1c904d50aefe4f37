"""The chaos run (issue 13 item 9): recorder, gateway and emulator in real time as separate
processes on python-can's ``udp_multicast`` bus, as the real-time lane runs them
(``rt_lane.py``: its process launcher, namespace set-up and ports are reused), while a seeded
scheduler injects random faults; then ``chaos_checks.py`` judges the run from its files.

    chaos_run.py OUT_DIR [--duration-s 60] [--seed N] [--netns auto|on|off]

Fault kinds (each at least once per run, in a seeded order, then seeded extras while the
``--duration-s`` fault phase lasts; see docs/FAULTS.md, "Chaos run"):

- ``kill``: SIGKILL of the gateway, of the emulator and of the recorder (all three), a seeded
  down time (0.5-2 s), then a restart (a new incarnation ``<role>.<n>`` with its own files);
- ``term``: SIGTERM of one process (seeded), awaited, then a restart;
- ``flap``: the emulator's and the gateway's link (each) gone for 1-3 s: the process is paused with
  SIGSTOP and resumed with SIGCONT (udp_multicast has no interface to take down without root;
  to the others a paused node is a node whose frames stop and whose inbox overflows);
- ``flood``: ``chaos_inject.py flood`` at 17k frames/s for 1.5-3 s (2x a saturated 1 Mbit/s bus):
  random frames and CRC-valid garbage on the emulator's ids;
- ``disk_full``: the gateway's ``--log`` is on a 16 MiB tmpfs (made inside the run's private
  mount namespace, so nothing outlives the run); the fault fills it to ENOSPC for 3-6 s,
  then frees it;
- ``poison``: ``chaos_inject.py poison``: a zenoh peer puts garbage on the rig's keys.

Every fault waits :data:`chaos_checks.SETTLE_S` after its end before the next one starts, so
each reaction is measured alone. An independent listener (python-can's ``can_logger``)
writes everything on the bus to ``bus.log``: the judge reads the gateway's demand from there.
Files: ``chaos.json`` (seed, faults with their times in ns since the Unix epoch, exit codes),
``bus.log``, ``run.<n>.rrd``, ``emulator.<n>.log``, ``gateway.<n>.log`` and ``<name>.out``.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import chaos_checks
from rt_lane import (
    INSIDE_EXIT_NO_NETNS,
    REPO,
    STARTUP_TIMEOUT_S,
    Lane,
    enter_namespace,
    free_tcp_port,
    hil_command,
    tcp_listening,
)

ROLES = ("recorder", "gateway", "emulator")
MANDATORY: tuple[tuple[str, str | None], ...] = (
    ("kill", "gateway"), ("kill", "emulator"), ("kill", "recorder"), ("term", None), ("flap", "emulator"),
    ("flap", "gateway"), ("flood", "bus"), ("disk_full", "log disk"), ("poison", "recorder"))
EXTRA_KINDS = ("kill", "term", "flap", "flood", "poison", "disk_full")
FLAP_TARGETS = ("emulator", "gateway")
LOG_DISK_SIZE = "16m"
FLOOD_RATE_HZ = 17_000.0  # 2x a saturated 1 Mbit/s bus of 8-byte frames (issue 13 item 7)
EMULATOR_DURATION_S = 7200.0  # longer than any run: the emulator is stopped with SIGTERM
BASELINE_S = 5.0  # undisturbed control before the first fault and after the last
FLUSH_S = 1.0  # the recorder's --flush-s: what a kill -9 may lose


class ChaosLane(Lane):
    """rt_lane's process launcher, its timeline printed as ``chaos:`` lines."""

    def event(self, text: str) -> None:
        self.events.append((time.time(), text))
        print(f"chaos: {text}", flush=True)


class Chaos:
    def __init__(self, out: Path, info: dict[str, Any], rng: random.Random) -> None:
        self.out, self.info, self.rng = out, info, rng
        self.lane = ChaosLane(out, info)
        self.count = dict.fromkeys(ROLES, 0)
        self.current: dict[str, str] = {}
        self.faults: list[dict[str, Any]] = []
        self.incarnations: dict[str, dict[str, Any]] = {}
        self.clock: list[tuple[int, int]] = []  # (monotonic ns, real-time ns) samples
        self.hil = hil_command()
        self.logdisk = out / "logdisk"
        self.bus = ["--interface", "udp_multicast", "--channel", info["group"],
                    "--bus-kwargs", f"port={info['udp_port']}", "hop_limit=0"]

    # --- processes --------------------------------------------------------------------------
    def start(self, role: str) -> str:
        n = self.count[role]
        self.count[role] += 1
        name = f"{role}.{n}"
        zport = self.info["zenoh_port"]
        zenoh = ["--connect", f"tcp/127.0.0.1:{zport}", "--listen", "tcp/127.0.0.1:0"]
        rig = ["--rig", self.info["rig"]]
        if role == "recorder":
            args = [*self.hil, "record", str(self.out / f"run.{n}.rrd"), *rig, "--listen",
                    f"tcp/127.0.0.1:{zport}", "--flush-s", str(FLUSH_S), "--quiet"]
        elif role == "gateway":
            args = [*self.hil, "gateway", *self.bus, *rig, *zenoh, "--log", str(self.logdisk / f"gateway.{n}.log")]
        else:
            args = [*self.hil, "emulator", *self.bus, *rig, *zenoh, "--cycle", self.info["cycle"], "--soc-start",
                    str(self.info["soc_start"]), "--duration-s", str(EMULATOR_DURATION_S),
                    "--log", str(self.out / f"emulator.{n}.log")]
        t_start = time.time_ns()
        launch_offset = time.time_ns() - time.monotonic_ns()  # ~ the epoch offset the process takes
        self.lane.start(name, args)
        ready = {"recorder": lambda: tcp_listening(zport),
                 "gateway": lambda: "gateway running" in self.lane.output(name),
                 "emulator": lambda: "emulator running" in self.lane.output(name)}[role]
        self.lane.wait_until(f"{name} running", ready, STARTUP_TIMEOUT_S)
        self.current[role] = name
        self.incarnations[name] = {"role": role, "n": n, "started_ns": t_start, "ready_ns": time.time_ns(),
                                   "expected_rc": 0, "launch_offset_ns": launch_offset}
        return name

    def stop(self, role: str, sig: int, expected_rc: int) -> int:
        name = self.current.pop(role)
        self.lane.stop(name, sig)
        self.incarnations[name].update(stopped_ns=time.time_ns(), signal=signal.Signals(sig).name,
                                       expected_rc=expected_rc)
        return int(self.lane.procs[name].returncode)

    # --- faults -----------------------------------------------------------------------------
    def inject(self, kind: str, target: str | None) -> dict[str, Any]:
        rng = self.rng
        fault: dict[str, Any] = {"kind": kind, "target": target or {"flood": "bus", "poison": "recorder",
                                                                    "disk_full": "log disk"}.get(kind)}
        if kind in ("kill", "term"):
            target = target or rng.choice(ROLES)
            fault["target"] = target
            fault["victim"] = self.current[target]
            fault["t0_ns"] = time.time_ns()
            fault["rc"] = self.stop(target, signal.SIGKILL if kind == "kill" else signal.SIGTERM,
                                    -signal.SIGKILL if kind == "kill" else 0)
            down_s = rng.uniform(0.5, 2.0)
            time.sleep(down_s)
            fault["t1_ns"] = time.time_ns()
            fault["restarted"] = self.start(target)
            fault["ready_ns"] = self.incarnations[fault["restarted"]]["ready_ns"]
        elif kind == "flap":
            target = target or rng.choice(FLAP_TARGETS)
            fault["target"] = target
            pid = self.lane.procs[self.current[target]].pid
            pause_s = rng.uniform(1.0, 3.0)
            fault["t0_ns"] = time.time_ns()
            os.kill(pid, signal.SIGSTOP)
            time.sleep(pause_s)
            os.kill(pid, signal.SIGCONT)
            fault["t1_ns"] = fault["ready_ns"] = time.time_ns()
        elif kind == "flood":
            fault.update(self.run_injector(["flood", "--group", self.info["group"], "--port",
                                            str(self.info["udp_port"]), "--rate-hz", str(FLOOD_RATE_HZ),
                                            "--duration-s", f"{rng.uniform(1.5, 3.0):.2f}"]))
        elif kind == "poison":
            fault.update(self.run_injector(["poison", "--zenoh-port", str(self.info["zenoh_port"]), "--rig",
                                            self.info["rig"], "--samples", "300", "--duration-s", "2"]))
        elif kind == "disk_full":
            fault.update(self.fill_log_disk(rng.uniform(3.0, 6.0)))
        self.lane.event(f"fault {kind}:{fault['target']} " + json.dumps({k: v for k, v in fault.items()
                                                                         if k not in ("kind", "target")}))
        return fault

    def run_injector(self, args: list[str]) -> dict[str, Any]:
        args = [*args, "--seed", str(self.rng.randrange(2**31))]
        proc = subprocess.run([sys.executable, str(Path(__file__).with_name("chaos_inject.py")), *args],
                              capture_output=True, text=True, cwd=REPO, timeout=STARTUP_TIMEOUT_S)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not lines:
            return {"injector_error": f"rc {proc.returncode}: {proc.stderr.strip()[-400:]}",
                    "t0_ns": time.time_ns(), "t1_ns": time.time_ns(), "ready_ns": time.time_ns()}
        result: dict[str, Any] = json.loads(lines[-1])
        result["ready_ns"] = result["t1_ns"]
        return result

    def fill_log_disk(self, hold_s: float) -> dict[str, Any]:
        if not self.info.get("logdisk"):
            return {"skipped": self.info.get("logdisk_error", "no size-limited log disk"),
                    "t0_ns": time.time_ns(), "t1_ns": time.time_ns(), "ready_ns": time.time_ns()}
        filler = self.logdisk / "filler"
        written = 0
        with open(filler, "wb", buffering=0) as f:
            for chunk in (1 << 20, 4096, 1):
                try:
                    while True:
                        written += f.write(b"\0" * chunk)
                except OSError as exc:
                    if exc.errno != errno.ENOSPC:
                        raise
        t0 = time.time_ns()
        time.sleep(hold_s)
        filler.unlink()
        t1 = time.time_ns()
        return {"t0_ns": t0, "t1_ns": t1, "ready_ns": t1, "filler_bytes": written}

    # --- the run ----------------------------------------------------------------------------
    def schedule(self) -> list[tuple[str, str | None]]:
        """Every mandatory kind once, in a seeded order (extras are drawn while time is left)."""
        plan = list(MANDATORY)
        self.rng.shuffle(plan)
        return plan

    def sample_clocks(self, stop: threading.Event) -> None:
        """(CLOCK_MONOTONIC, CLOCK_REALTIME) pairs every 0.2 s: the processes stamp their logs and
        records with monotonic time + an epoch offset taken once at their start, the listener's
        kernel and this scheduler use real time, and on this machine the two drift apart (~5 ms/s
        measured, and a 5 s step once): the judge maps everything onto monotonic time."""
        while True:
            self.clock.append((time.monotonic_ns(), time.time_ns()))
            if stop.wait(0.2):
                return

    def run(self, duration_s: float) -> int:
        lane, rng = self.lane, self.rng
        status = 1
        stop_sampling = threading.Event()
        sampler = threading.Thread(target=self.sample_clocks, args=(stop_sampling,), name="clock-sampler")
        sampler.start()
        try:
            self.mount_log_disk()
            lane.start("listener", [str(Path(sys.executable).parent / "can_logger"), "-i", "udp_multicast", "-c",
                                    self.info["group"], "--bus-kwargs", f"port={self.info['udp_port']}",
                                    "hop_limit=0", "-f", str(self.out / "bus.log")])
            lane.wait_until("listener on the bus", lambda: "Connected to" in lane.output("listener"),
                            STARTUP_TIMEOUT_S)
            for role in ROLES:
                self.start(role)
            time.sleep(BASELINE_S)
            plan = self.schedule()
            t_phase = time.monotonic()
            i = 0
            while i < len(plan) or time.monotonic() - t_phase < duration_s:
                if i < len(plan):
                    kind, target = plan[i]
                else:
                    kind, target = rng.choice(EXTRA_KINDS), None
                    if kind == "disk_full" and not self.info.get("logdisk"):
                        continue
                i += 1
                time.sleep(rng.uniform(0.5, 2.0))
                self.faults.append(self.inject(kind, target))
                time.sleep(chaos_checks.SETTLE_S)
            self.info["fault_phase_s"] = round(time.monotonic() - t_phase, 1)
            time.sleep(BASELINE_S)
            self.info["end_ns"] = time.time_ns()
            self.stop("emulator", signal.SIGTERM, 0)
            time.sleep(0.5)
            self.stop("gateway", signal.SIGTERM, 0)
            time.sleep(1.0)  # the last telemetry reaches the recorder
            self.stop("recorder", signal.SIGTERM, 0)
            time.sleep(0.5)
            lane.stop("listener", signal.SIGINT)
            status = 0
        except (RuntimeError, OSError) as exc:
            lane.event(f"FAIL {type(exc).__name__}: {exc}")
            self.info["failure"] = str(exc)
        finally:
            stop_sampling.set()
            sampler.join()
            lane.cleanup()
            self.save_log_disk()
            self.info.update(events=lane.events, faults=self.faults, incarnations=self.incarnations,
                             clock=self.clock)
            (self.out / "chaos.json").write_text(json.dumps(self.info, indent=1) + "\n")
        return status

    def mount_log_disk(self) -> None:
        self.logdisk.mkdir()
        if not self.info.get("private_mounts"):
            self.info["logdisk_error"] = "no private mount namespace: the log disk is a plain directory"
            return
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={LOG_DISK_SIZE}", "chaoslog", str(self.logdisk)],
                              capture_output=True, text=True)
        if done.returncode == 0:
            self.info["logdisk"] = f"tmpfs size={LOG_DISK_SIZE} in the run's private mount namespace"
        else:
            self.info["logdisk_error"] = f"mount tmpfs: {done.stderr.strip()}"

    def save_log_disk(self) -> None:
        """Copy the gateway's logs out of the tmpfs (it vanishes with the namespace)."""
        for path in sorted(self.logdisk.glob("gateway.*")):
            shutil.copy2(path, self.out / path.name)
        if self.info.get("logdisk"):
            subprocess.run(["umount", str(self.logdisk)], capture_output=True)


def run_inside(out: Path, duration_s: float) -> int:
    info = enter_namespace(out / "chaos.json")
    if isinstance(info, int):
        return info
    return Chaos(out, info, random.Random(info["seed"])).run(duration_s)


def orchestrate(args: argparse.Namespace, out: Path, seed: int) -> int:
    """Run the processes and the faults (in a private network and mount namespace where this
    user may make one, as rt_lane.py does); 0 when the run went to its end."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    rnd = random.Random(seed)
    info: dict[str, Any] = {
        "seed": seed, "duration_s": args.duration_s, "cycle": args.cycle, "soc_start": args.soc_start,
        "rig": args.rig, "group": f"239.{rnd.randint(1, 254)}.{rnd.randint(0, 255)}.{rnd.randint(1, 254)}",
        "udp_port": rnd.randint(20000, 39999), "rc": {}, "dt_s": 0.1, "flush_s": FLUSH_S,
    }
    if args.netns != "off" and shutil.which("unshare") and shutil.which("ip"):
        info.update(where="netns", private_mounts=True)
        (out / "chaos.json").write_text(json.dumps(info, indent=1) + "\n")
        unshare = ["unshare", "-n", "-m"] if os.geteuid() == 0 else ["unshare", "-r", "-n", "-m"]
        cmd = [*unshare, sys.executable, str(Path(__file__).resolve()), str(out), "--inside",
               "--duration-s", str(args.duration_s)]
        proc = subprocess.run(cmd, cwd=REPO)
        saved = json.loads((out / "chaos.json").read_text()) if (out / "chaos.json").is_file() else info
        if proc.returncode != INSIDE_EXIT_NO_NETNS and "events" in saved:
            return proc.returncode
        if args.netns == "on":
            print(f"chaos: error: no private network namespace: {saved.get('netns_error', proc.returncode)}",
                  file=sys.stderr)
            return 2
        print(f"chaos: no private network namespace ({saved.get('netns_error', 'unshare failed')}); "
              "using host loopback multicast", flush=True)
        info["netns_error"] = saved.get("netns_error", f"unshare exit {proc.returncode}")
        for leftover in out.iterdir():
            if leftover.name != "chaos.json":
                shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink()
    info.update(where="host", private_mounts=False, zenoh_port=free_tcp_port())
    return Chaos(out, info, random.Random(seed)).run(args.duration_s)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path)
    p.add_argument("--duration-s", type=float, default=60.0, help="fault phase (s); every kind runs at least once")
    p.add_argument("--seed", type=int, default=None, help="scheduler seed (default: random, printed)")
    p.add_argument("--cycle", default="wltc")
    p.add_argument("--soc-start", type=float, default=0.40)
    p.add_argument("--rig", default="chaos")
    p.add_argument("--netns", choices=("auto", "on", "off"), default="auto")
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    out: Path = args.out.resolve()
    if args.inside:
        return run_inside(out, args.duration_s)
    seed = args.seed if args.seed is not None else random.SystemRandom().randrange(2**31)
    replay = f"make chaos CHAOS_SEED={seed} CHAOS_S={args.duration_s:g}"
    print(f"chaos: seed {seed} (replay: {replay}), fault phase {args.duration_s:g} s, files in {out}", flush=True)
    rc = orchestrate(args, out, seed)
    if rc == 2 and not (out / "chaos.json").is_file():
        return 2
    verdict = chaos_checks.main([str(out)]) if (out / "chaos.json").is_file() else 1
    if rc != 0 or verdict != 0:
        print(f"chaos: FAILED (run rc {rc}, judge rc {verdict}); replay: {replay}", flush=True)
        return 1
    print(f"lanes: chaos lane ran ({args.duration_s:g} s fault phase, seed {seed}): every fault survived", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
