"""A service started by the launcher stops (the SIGTERM way) once its parent is gone (issue 22)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from foundation import service
from foundation.errors import UsageError

#: a "service" that installs the stop flag, watches its parent and reports how it stopped
CHILD = """
from foundation import service
stop = service.StopFlag().install()
service.watch_parent(period=0.05)
print("stopped by", stop.signal if stop.wait(10) else "nothing", flush=True)
"""


def test_without_the_launchers_variable_nothing_is_watched(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(service.PARENT_ENV, raising=False)
    assert service.watch_parent() is None


def test_a_bad_parent_pid_is_a_usage_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(service.PARENT_ENV, "launcher")
    with pytest.raises(UsageError, match=service.PARENT_ENV):
        service.watch_parent()


@pytest.mark.parametrize("pdeathsig", ["0", "1"])
def test_a_service_whose_parent_is_not_the_launcher_stops_with_sigterm(pdeathsig: str) -> None:
    # the recorded parent is not this child's parent: as if the launcher had died and the child been re-parented
    env = {**os.environ, service.PARENT_ENV: str(os.getppid()), service.PDEATHSIG_ENV: pdeathsig}
    proc = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=30)
    assert proc.stdout.strip() == f"stopped by {int(signal.SIGTERM)}", proc.stderr


def test_a_service_whose_parent_lives_keeps_running() -> None:
    env = {**os.environ, service.PARENT_ENV: str(os.getpid()), service.PDEATHSIG_ENV: "1"}
    child = CHILD.replace("stop.wait(10)", "stop.wait(0.5)")
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, env=env, timeout=30)
    assert proc.stdout.strip() == "stopped by nothing", proc.stderr
