"""The group watchdog (`mil_tune.reaper --group`): the process group it watches ends once its driver is
gone, however the driver ended; `mil-tune ui` uses it for its MLflow server (tests/test_run.py runs that
end to end for Ctrl-C and SIGHUP)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

# A driver as `mil-tune ui` is one: it starts a server in a session of its own (here `sleep`, with a child of
# its own, as MLflow's server has its uvicorn worker), then the watchdog, then prints the group and waits.
DRIVER = textwrap.dedent("""
    import subprocess, sys, time
    from mil_tune.reaper import start_group_watchdog
    server = subprocess.Popen(["sh", "-c", "sleep 300 & sleep 300"], start_new_session=True)
    start_group_watchdog(server.pid)
    print(server.pid, flush=True)
    time.sleep(300)
""")


def _group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_killed_driver_takes_its_servers_group_with_it():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, text=True, cwd=root,
                              env={**os.environ, "PYTHONPATH": root})
    group = int(driver.stdout.readline())
    try:
        assert _group_alive(group)
        driver.send_signal(signal.SIGKILL)  # no handler, no finally: only the watchdog can end the group
        driver.wait(timeout=10)
        deadline = time.time() + 20
        while _group_alive(group) and time.time() < deadline:
            time.sleep(0.2)
        assert not _group_alive(group)
    finally:
        if _group_alive(group):
            os.killpg(group, signal.SIGKILL)
