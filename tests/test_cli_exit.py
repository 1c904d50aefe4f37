"""The `hil` console script leaves without interpreter finalisation, but only after what
finalisation would do that matters: non-daemon threads joined, atexit handlers run (logging,
Rerun's and zenoh's flushes), stdio flushed, main's exit code kept."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def run_entry(tmp_path: Path, argv: list[str]) -> subprocess.CompletedProcess[str]:
    script = textwrap.dedent(f"""
        import atexit, sys, threading, time
        from pathlib import Path
        out = Path({str(tmp_path)!r})
        atexit.register(lambda: (out / "atexit").write_text("ran"))
        def late():
            time.sleep(0.3)
            (out / "thread").write_text("done")
        threading.Thread(target=late).start()  # non-daemon: must finish before the exit
        sys.argv = ["hil", *{argv!r}]
        from gateway.app.cli import entry
        entry()
        (out / "after").write_text("entry returned")  # never: entry() leaves the process
    """)
    return subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                          timeout=300, check=False)


def test_exit_code_atexit_and_threads_are_kept(tmp_path: Path) -> None:
    done = run_entry(tmp_path, ["simulate", "--cycle", "nedc", "--mode", "aer", "--json"])
    assert done.returncode == 0, done.stderr
    assert '"aer_km"' in done.stdout  # flushed although os._exit skips Python's own flush
    assert (tmp_path / "atexit").read_text() == "ran"
    assert (tmp_path / "thread").read_text() == "done"
    assert not (tmp_path / "after").exists()


def test_usage_errors_and_help_keep_argparses_codes(tmp_path: Path) -> None:
    assert run_entry(tmp_path, ["--help"]).returncode == 0
    bad = run_entry(tmp_path, ["simulate", "--no-such-flag"])
    assert bad.returncode == 2 and "unrecognized arguments" in bad.stderr
    missing = run_entry(tmp_path, ["simulate", "--cycle", "no-such-cycle"])
    assert missing.returncode == 2 and "no-such-cycle" in missing.stderr
    assert (tmp_path / "atexit").read_text() == "ran"
