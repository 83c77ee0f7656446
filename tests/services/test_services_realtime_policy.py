"""The realtime policy: SCHED_FIFO for the loop thread, one step below for every other thread
of the process, affinity for all, memory locked (services.shell.pacer.apply_realtime_policy).

It runs in a child process, so this test process keeps its normal scheduling."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from helpers import fifo_permitted

REPO = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(
    """
    import json, os, threading
    from qddhand.services.shell.log import service_log
    from qddhand.services.shell.pacer import apply_realtime_policy, process_threads

    release = threading.Event()
    helpers = [threading.Thread(target=release.wait, daemon=True) for _ in range(3)]
    for t in helpers:
        t.start()
    apply_realtime_policy(service_log("policy", "warning"), 20, "0")
    me = threading.get_native_id()
    out = {
        str(tid): {
            "loop": tid == me,
            "fifo": os.sched_getscheduler(tid) == os.SCHED_FIFO,
            "priority": os.sched_getparam(tid).sched_priority,
            "cpus": sorted(os.sched_getaffinity(tid)),
        }
        for tid in process_threads()
    }
    release.set()
    locked = [l for l in open("/proc/self/status") if l.startswith("VmLck:")][0]
    print(json.dumps({"threads": out, "locked_kb": int(locked.split()[1])}))
    """
)


@pytest.mark.skipif(not fifo_permitted(), reason="needs CAP_SYS_NICE for SCHED_FIFO")
def test_the_loop_thread_runs_fifo_and_every_other_thread_one_step_below():
    done = subprocess.run(
        [sys.executable, "-c", CHILD],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    report = json.loads(done.stdout)
    assert report["locked_kb"] > 0  # mlockall: the pages touched so far are locked
    threads = report["threads"]
    assert len(threads) >= 4  # the loop thread and the three helpers
    for tid, t in threads.items():
        assert t["fifo"], f"thread {tid} left at normal scheduling"
        assert t["priority"] == (20 if t["loop"] else 19), (tid, t)
        assert t["cpus"] == [0], (tid, t)
    assert sum(t["loop"] for t in threads.values()) == 1
