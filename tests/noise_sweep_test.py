"""comparisons/noise_sweep.py: an interrupted sweep ends with one line and exit code 130 (issue 15)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "comparisons" / "noise_sweep.py"


def _as_from_a_terminal():
    # A command started from a terminal has SIGINT at its default and unblocked. A child inherits
    # an ignored or blocked SIGINT from this process (the full suite's earlier tests can leave it
    # so), and then it never sees the Ctrl-C this test sends.
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")  # on the test (it did nothing on the helper)
def test_ctrl_c_exits_130_with_one_line(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.Popen([sys.executable, str(SCRIPT), "--out", str(tmp_path / "out"), "--backend", "serial",
                             "--quiet", "--seeds", "50"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=SCRIPT.parent, start_new_session=True, preexec_fn=_as_from_a_terminal)
    results = tmp_path / "out" / "results.json"
    deadline = time.monotonic() + 300
    while not results.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    # the Ctrl-C is sent once the sweep is past its start-up (its first results written): 50 seeds serially
    # take minutes, so it is mid-run; the deadline is only a guard against a hung child, not a timing claim
    assert proc.poll() is None, proc.communicate()
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole foreground group
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: interrupted"), err
    assert "Traceback" not in err
