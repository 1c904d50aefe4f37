"""Shared hosts (issue 11.10): two people who keep the defaults never see each other's telemetry.

Users are simulated through the environment ($USER, no $HIL_RIG). Their names carry a
random suffix so that two copies of this test running at once on a shared machine (other
worktrees, CI) do not meet either.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import uuid
from pathlib import Path

from net_support import wait_for
from rerun.chunk import RrdReader

from dashboards.recorder import Recorder
from runtime.telemetry.publisher import ZenohPublisher
from runtime.telemetry.settings import (
    DEFAULT_LISTEN,
    RIG_PORT_BASE,
    RIG_PORT_SPAN,
    ZenohSettings,
    default_rig,
    get_value,
    rig_port,
    zenoh_config,
)

ROOT = Path(__file__).resolve().parents[1]


def two_users() -> tuple[dict[str, str], dict[str, str]]:
    """Environments of two users whose default rigs get different ports."""
    while True:
        tag = uuid.uuid4().hex[:8]
        alice, bob = {"USER": f"alice{tag}"}, {"USER": f"bob{tag}"}
        if rig_port(default_rig(alice)) != rig_port(default_rig(bob)):
            return alice, bob


def test_default_rig_comes_from_the_user_and_picks_the_port():
    assert default_rig({"USER": "alice"}) == "rig-alice"
    assert default_rig({"LOGNAME": "bob"}) == "rig-bob"
    assert default_rig({"USER": "ann marie/x*"}) == "rig-ann_marie_x"  # one key chunk
    assert default_rig({"USER": "alice", "HIL_RIG": "bench2"}) == "bench2"
    for rig in ("rig-alice", "rig-bob", "bench2"):
        assert RIG_PORT_BASE <= rig_port(rig) < RIG_PORT_BASE + RIG_PORT_SPAN
        assert rig_port(rig) == rig_port(rig)
    assert rig_port(None) == 7447
    config = zenoh_config(ZenohSettings(), environ={}, rig="rig-alice")
    port = rig_port("rig-alice")
    assert get_value(config, "listen/endpoints") == [f"tcp/127.0.0.1:{port}", "tcp/127.0.0.1:0"]
    assert get_value(config, "connect/endpoints") == [f"tcp/127.0.0.1:{port}"]
    assert get_value(config, "scouting/multicast/enabled") is False
    # without a rig (hil router, tools) the defaults stay 7447
    assert get_value(zenoh_config(ZenohSettings(), environ={}), "listen/endpoints") == list(DEFAULT_LISTEN)


def test_two_users_with_default_rigs_and_recorders_do_not_cross(tmp_path):
    users = two_users()
    recorders, threads, stops, pubs = [], [], [], []
    try:
        for n, env in enumerate(users):
            # `hil record FILE` with every default: all of hil/**, on this user's default port
            rec = Recorder("hil/**", tmp_path / f"user{n}.rrd", ZenohSettings(), environ=env)
            stop = threading.Event()
            thread = threading.Thread(target=rec.run, args=(stop,), daemon=True)
            thread.start()
            assert rec.ready.wait(90)
            recorders.append(rec), stops.append(stop), threads.append(thread)
        for env in users:  # `hil gateway` with every default
            pubs.append(ZenohPublisher(default_rig(env), ZenohSettings(), environ=env, congestion="block"))
        for rec, env in zip(recorders, users, strict=True):
            own = f"{default_rig(env)}/gateway"
            assert wait_for(lambda rec=rec, own=own: own in rec.stats.alive), rec.stats.alive
        for i in range(100):
            for pub in pubs:
                pub.publish("gateway/ems", {"sim_time_s": 0.1 * i, "t_ns": i, "step": i})
        assert all(p.flush(15.0) for p in pubs)
        for rec in recorders:
            assert wait_for(lambda rec=rec: rec.stats.records >= 100)
    finally:
        for pub in pubs:
            pub.close()
        for stop, thread in zip(stops, threads, strict=True):
            stop.set()
            thread.join(30)
    for rec, env in zip(recorders, users, strict=True):
        rig = default_rig(env)
        stats = rec.stats
        # everything of its own user, nothing of the other's (both published the same way)
        assert stats.rigs == (rig,) and stats.records == 100, stats
        assert {who.split("/")[0] for who in stats.alive + stats.lost} == {rig}


def test_two_demos_by_different_users_do_not_cross(tmp_path):
    procs = []
    for n, env in enumerate(two_users()):
        environ = {k: v for k, v in os.environ.items() if k not in ("HIL_RIG", "LOGNAME")} | env
        out = tmp_path / f"demo{n}"
        procs.append((env, out, subprocess.Popen(
            [sys.executable, "-m", "gateway.app.cli", "demo", "--out", str(out), "--duration-s", "20",
             "--json"], cwd=ROOT, env=environ, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    for env, out, proc in procs:
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr[-2000:]
        summary = json.loads(stdout)
        recording = summary["recording"]
        assert recording["complete"] and recording["published"] == recording["recorded"] > 0
        entries = RrdReader(out / "demo.rrd").recordings()
        assert len(entries) == 1 and entries[0].recording_id.startswith(default_rig(env) + "-")
