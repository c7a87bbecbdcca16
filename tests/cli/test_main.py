"""``python -m roigd`` is the ``roigd`` command."""

from __future__ import annotations

import subprocess
import sys

import roigd


def test_python_dash_m_runs_the_command_line():
    done = subprocess.run([sys.executable, "-m", "roigd", "--version"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and roigd.__version__ in done.stdout + done.stderr
    bad = subprocess.run([sys.executable, "-m", "roigd", "eval", "--checkpoint", "/no/such.pt", "--data", "/no",
                          "--format", "vmrd"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "/no" in bad.stderr
