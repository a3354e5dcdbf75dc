"""Ctrl-C: one stops a long command within 2 s with exit code 130; a second never prints a traceback."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "killpg"), reason="needs POSIX process groups")


def _start(tmp_path: Path, *argv: str) -> subprocess.Popen:
    env = dict(os.environ, ECOCRUISE_CACHE=str(tmp_path / "cache"), PYTHONUNBUFFERED="1")
    # Its own process group, like a shell job: Ctrl-C reaches the command and every worker it forked. SIGINT
    # is reset to its default in the child as in an interactive shell: a test runner started in the background
    # (a CI job) inherits it ignored, and Python then never turns it into KeyboardInterrupt.
    return subprocess.Popen([sys.executable, "-m", "ecocruise.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for(proc: subprocess.Popen, text: str, timeout_s: float = 300.0) -> None:
    """Read the command's stderr until a line contains ``text`` (the stage to interrupt has begun)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stderr], [], [], 1.0)
        if ready:
            line = proc.stderr.readline().decode()
            if text in line:
                return
            if not line and proc.poll() is not None:
                break
    raise AssertionError(f"the command never logged {text!r} (exit code {proc.poll()})")


def _interrupt(proc: subprocess.Popen, times: int, after_s: float) -> tuple[float, str]:
    time.sleep(after_s)
    assert proc.poll() is None, "the command ended before it was interrupted"
    t0 = time.monotonic()
    for i in range(times):
        if i:
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return time.monotonic() - t0, err.decode()


@pytest.mark.parametrize("times", [1, 2])
def test_ctrl_c_while_the_training_set_is_computed_on_the_pool(tmp_path, times):
    proc = _start(tmp_path, "train", "--length-km", "30", "--out", str(tmp_path / "model"), "--workers", "2")
    took, err = _interrupt(proc, times, after_s=4.0)
    assert proc.returncode == 130, err
    assert took < 2.0, f"took {took:.2f} s to stop"
    assert "Traceback" not in err and err.rstrip().endswith("ecocruise: interrupted")
    assert not (tmp_path / "model" / "manifest.json").exists()


@pytest.mark.parametrize("times", [1, 2])
def test_ctrl_c_while_the_network_trains(tmp_path, times):
    # A short training set first (cached), then a fit, interrupted once it has begun: on a fast machine the
    # whole second command (early stopping included) took under 4 s, so a fixed delay could miss the fit.
    first = _start(tmp_path, "train", "--length-km", "30", "--set-points", "25,30", "--epochs", "1",
                   "--out", str(tmp_path / "m1"))
    assert first.wait(timeout=300) == 0, first.stderr.read().decode()
    proc = _start(tmp_path, "train", "--length-km", "30", "--set-points", "25,30", "--epochs", "100000",
                  "--out", str(tmp_path / "m2"))
    _wait_for(proc, "fitting the")
    took, err = _interrupt(proc, times, after_s=1.0)
    assert proc.returncode == 130, err
    assert took < 2.0, f"took {took:.2f} s to stop"
    assert "Traceback" not in err and err.rstrip().endswith("ecocruise: interrupted")
