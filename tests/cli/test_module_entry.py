"""``python -m pitfleet`` is the ``pitfleet`` command."""

import subprocess
import sys


def test_python_m_pitfleet_runs_the_command():
    done = subprocess.run([sys.executable, "-m", "pitfleet", "--version"], capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 0 and done.stdout.startswith("pitfleet ")
    bad = subprocess.run([sys.executable, "-m", "pitfleet", "no-such-command"], capture_output=True, text=True,
                         timeout=60, check=False)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
