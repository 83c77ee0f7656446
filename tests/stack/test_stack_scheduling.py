"""Realtime scheduling (docs/how-to/run-realtime.md, docs/design.md §9): ``--rt-priority 50``
(the default on a machine with more cores than the stack's busy loops) runs the loops
SCHED_FIFO 50 with their memory locked where the process may; where it may not
(CAP_SYS_NICE dropped), one warning line and normal scheduling; ``--rt-priority 0`` and the
default on fewer cores keep normal scheduling."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import fifo_permitted

from qddhand.services.shell.pacer import auto_rt_priority

REPO = Path(__file__).resolve().parents[2]
LOOPS = ("physics", "foc0", "foc1", "coordinator")

pytestmark = [pytest.mark.stack, pytest.mark.serial]  # realtime timing: nothing beside it


def run_press(tmp_path: Path, hand_id: str, *args: str, prefix: tuple[str, ...] = ()):
    """A 0.5 s realtime press (judged, too short to pass), not recorded: its output and its
    services' logs."""
    logs = tmp_path / "logs"
    cmd = [*prefix, sys.executable, "-m", "qddhand", "run", "press", "--clock", "realtime"]
    cmd += ["--hand-id", hand_id, "--set", "duration_s=0.5", "--no-record", "--log-dir", str(logs)]
    done = subprocess.run(
        [*cmd, *args], cwd=REPO, capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode in (0, 1), done.stdout + done.stderr  # judged: too short to pass
    return done.stdout, {n: (logs / f"{n}.log").read_text() for n in LOOPS}


@pytest.mark.skipif(not fifo_permitted(), reason="needs CAP_SYS_NICE for SCHED_FIFO")
def test_rt_priority_50_puts_the_loops_under_fifo_with_locked_memory(tmp_path, hand_id):
    out, logs = run_press(tmp_path, hand_id, "--rt-priority", "50")
    assert "deadlines (SCHED_FIFO 50):" in out and "warning" not in out, out
    for name, log in logs.items():
        assert 'msg="SCHED_FIFO priority set" priority=50' in log, name
        assert 'msg="memory locked"' in log, name


@pytest.mark.parametrize("args", [("--rt-priority", "0"), ()], ids=["0", "default"])
def test_rt_priority_0_and_the_default_on_few_cores_keep_normal_scheduling(tmp_path, hand_id, args):
    if not args and auto_rt_priority("realtime"):
        pytest.skip("this machine has more cores than the stack's busy loops: FIFO by default")
    out, logs = run_press(tmp_path, hand_id, *args)
    assert "deadlines (normal scheduling):" in out and "warning" not in out, out
    assert not [n for n, log in logs.items() if "SCHED_FIFO" in log]


@pytest.mark.skipif(not shutil.which("setpriv"), reason="needs setpriv (util-linux)")
def test_without_permission_one_warning_line_and_normal_scheduling(tmp_path, hand_id):
    drop = ("setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice", "--")
    out, logs = run_press(tmp_path, hand_id, "--rt-priority", "50", prefix=drop)
    warnings = [ln for ln in out.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1, out
    assert "realtime scheduling not permitted" in warnings[0] and "CAP_SYS_NICE" in warnings[0]
    assert "deadlines (normal scheduling):" in out, out
    assert not [n for n, log in logs.items() if "SCHED_FIFO" in log]  # not tried again
