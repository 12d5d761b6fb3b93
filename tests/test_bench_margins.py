"""``bench/bench_margins.py`` for real, briefly: the composed arm against the twin with
the robot's watchdog margins (TWIN_OVERRIDES widens none of joint_can's) runs idle,
then is SIGKILLed with every drive enabled, and every drive stops itself by its
consumer heartbeat (Quick Stop Active: the bench asserts the cause and the state from
the twin's record). The delays are its figures, not asserted (a shared machine)."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import REPO
from exo_bringup.twin import TWIN_OVERRIDES


def test_a_killed_control_process_quick_stops_every_drive_with_the_robots_margins():
    widened = {k for k, _ in TWIN_OVERRIDES["joint_can"]} & {
        "cycle_timeout", "heartbeat_timeout", "consumer_heartbeat_time"}
    assert not widened  # the file's margins: the drives' 150 ms, not the twin's own
    proc = subprocess.run([sys.executable, str(REPO / "bench" / "bench_margins.py"),
                           "--seconds", "2", "--kills", "1", "--json"],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (line,) = proc.stdout.strip().splitlines()  # --json: the JSON line only
    out = json.loads(line)
    print("bench_margins:", line)
    assert out["idle"]["stack_alive_at_end"] and out["idle"]["stack_exit"] == 0
    kill = out["kill"]
    assert kill["drives"] == kill["reacted"] == 7, kill  # every drive stopped itself
