"""Live view (issue 11.5): an operator watches a running rig while the recorder writes the .rrd.

`hil record --live-port P` serves each rig's recording on rerun+http://127.0.0.1:P/proxy
(a Rerun gRPC server, loopback only) with our blueprint. Tested headless: a screenshot of
the live stream is taken while a publisher is still streaming, and the file written at
the same time still holds every record.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from net_support import free_port, wait_for
from test_dashboard import colored_pixels, needs_vulkan
from test_recorder import ems_record, plant_record, rrd_verify

from dashboards import readback, rrd_files
from dashboards.recorder import Recorder
from dashboards.screenshot import is_live_url, main_dashboard
from runtime.telemetry.publisher import ZenohPublisher
from runtime.telemetry.settings import ZenohSettings


def test_live_urls_are_told_from_files():
    assert is_live_url("rerun+http://127.0.0.1:9876/proxy")
    assert not is_live_url("out/demo/demo.rrd")


@needs_vulkan
@pytest.mark.timeout(300)
def test_screenshot_of_the_live_stream_during_a_run(tmp_path):
    from PIL import Image

    port, live_port = free_port(), free_port()
    out = tmp_path / "live.rrd"
    recorder = Recorder("rigL", out, ZenohSettings.loopback(listen_port=port), flush_interval_s=0.5,
                        live_port=live_port)
    stop = threading.Event()
    thread = threading.Thread(target=recorder.run, args=(stop,), daemon=True)
    thread.start()
    assert recorder.ready.wait(90)
    assert recorder.stats.live == (f"rigL rerun+http://127.0.0.1:{live_port}/proxy",)
    pubs = [ZenohPublisher("rigL", ZenohSettings.loopback(connect_ports=[port]), process=p, congestion="block")
            for p in ("gateway", "emulator")]
    streaming = threading.Event()
    done = threading.Event()
    sent = [0]

    def stream() -> None:  # 10 simulated s per 0.1 wall s until the screenshot is taken (at most 60k)
        i = 0
        while not done.is_set() and i < 60_000:
            for _ in range(100):
                pubs[0].publish("gateway/ems", ems_record(i))
                pubs[1].publish("emulator/plant", plant_record(i))
                i += 1
            sent[0] = i
            if i >= 600:
                streaming.set()
            time.sleep(0.1)

    feeder = threading.Thread(target=stream, daemon=True)
    feeder.start()
    png = tmp_path / "live.png"
    try:
        assert streaming.wait(60)
        assert wait_for(lambda: recorder.stats.flushed >= 600, 60)
        url = f"rerun+http://127.0.0.1:{live_port}/proxy"
        assert main_dashboard([url, "--screenshot", str(png)]) == 0
        # taken during the run: the recorder is still recording and its file is not finished
        assert thread.is_alive() and not rrd_files.has_footer(out)
    finally:
        done.set()
        feeder.join(30)
        for pub in pubs:
            assert pub.flush(60)
        total = 2 * sent[0]
        wait_for(lambda: recorder.stats.records >= total, 60)
        for pub in pubs:
            pub.close()
        stop.set()
        thread.join(120)
    image = np.asarray(Image.open(png).convert("RGB"))
    assert image.shape[0] >= 540 and image.shape[1] >= 960
    rows_y = [(0.08, 0.34), (0.40, 0.65)]

    def cell(row: int, col: int) -> tuple[float, float, float, float]:
        return (col / 3 + 0.17, rows_y[row][0], col / 3 + 0.33, rows_y[row][1])

    # our blueprint's Overview grid, with data in the power, SoC, cell, cost, window, delta panels
    counts = {name: colored_pixels(image, box) for name, box in {
        "power": cell(0, 0), "soc": cell(0, 1), "cell voltage": cell(0, 2),
        "window cost": cell(1, 0), "chosen window": cell(1, 1), "delta": cell(1, 2)}.items()}
    assert all(c > 150 for c in counts.values()), counts
    # and the file written meanwhile holds everything that was published
    assert recorder.stats.records == total and rrd_verify(out).returncode == 0
    _, steps = readback.read_scalars(out, "/gateway/status/step")
    assert list(steps) == [float(i) for i in range(sent[0])]


def test_a_live_port_in_use_is_refused_at_start_naming_it(tmp_path, capsys):
    import socket

    from dashboards.record_cli import main_record

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main_record([str(tmp_path / "x.rrd"), "--rig", "r", "--live-port", str(port)]) == 2
    assert f"error: --live-port {port}: 127.0.0.1:{port} is not free" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()
