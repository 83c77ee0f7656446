"""Replay onto a real Zenoh router: byte-identical payloads, rehomed keys, order, timing,
loop, topic filter, Ctrl-C. The router is a subprocess of this module (killed at the end)."""

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from helpers import standalone_router

from qddhand.launcher import free_port
from qddhand.proto import keys
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.replay import replay
from qddhand.recorder.selection import Selection

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    with standalone_router(tmp_path_factory.mktemp("router") / "router.log") as port:
        yield f"tcp/127.0.0.1:{port}"


class Listener:
    """A subscriber session of the test process on ``hand/{hand_id}/**``."""

    def __init__(self, endpoint: str, hand_id: str) -> None:
        conf = zenoh.Config.from_json5(
            '{mode: "client", scouting: {multicast: {enabled: false}, gossip: {enabled: false}}}'
        )
        conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
        self.got: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()
        self.session = zenoh.open(conf)
        self.session.declare_subscriber(keys.everything(hand_id), self._on)
        time.sleep(0.3)  # let the router learn the subscription

    def _on(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.got.append((str(s.key_expr), s.payload.to_bytes()))

    def wait(self, n: int, timeout_s: float = 10.0) -> list[tuple[str, bytes]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.got) >= n:
                    break
            time.sleep(0.02)
        time.sleep(0.1)  # anything extra would show up now
        with self.lock:
            return list(self.got)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def listener(router, request):
    made = []

    def make(hand_id):
        ln = Listener(router, hand_id)
        made.append(ln)
        return ln

    yield make
    for ln in made:
        ln.close()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    p = tmp_path_factory.mktemp("replay") / "small.mcap"
    synthetic.write_session(p, ticks=40)
    return p


def _expected(path, hand_id, topics=None):
    rec = open_recording(path)
    return [(keys.rehome(k, hand_id), data) for k, _, _, data in rec.messages(topics)]


def test_max_rate_new_hand_byte_identical_in_order(router, listener, small):
    ln = listener("h7")
    res = replay(small, rate=None, hand_id="h7", connect=router, progress=False)
    want = _expected(small, "h7")
    got = ln.wait(len(want))
    assert res.messages == len(want) and res.passes == 1 and not res.interrupted
    assert all(k.startswith("hand/h7/") for k in res.keys)
    assert len(got) == len(want)
    assert got == want  # same keys (rehomed), same bytes, same order
    # The payload still says what was recorded (tick/t_ns unchanged), health and verdict too.
    assert any(k == "hand/h7/verdict" for k, _ in got)
    assert any(k == "hand/h7/health/physics" for k, _ in got)


def test_original_hand_not_touched_when_rehomed(router, listener, small):
    original = listener("h0")
    moved = listener("h8")
    replay(small, rate=None, hand_id="h8", connect=router, progress=False)
    want = _expected(small, "h8")
    assert len(moved.wait(len(want))) == len(want)
    # only the live router's own health may show up under h0, nothing replayed
    assert [k for k, _ in original.got if k != "hand/h0/health/router"] == []


def test_keys_filter_and_loop(router, listener, small):
    ln = listener("h5")
    res = replay(
        small,
        rate=None,
        hand_id="h5",
        connect=router,
        selection=Selection(keys=("hand/*/finger/1/*", "hand/*/verdict")),
        loop=True,
        max_passes=3,
        progress=False,
    )
    one = _expected(
        small,
        "h5",
        ["hand/h0/finger/1/" + s for s in ("encoder", "command")] + ["hand/h0/verdict"],
    )
    got = ln.wait(3 * len(one))
    assert res.passes == 3 and res.messages == 3 * len(one)
    assert sorted(got) == sorted(one * 3)
    assert [k for k, _ in got].count("hand/h5/verdict") == 3
    assert {k for k, _ in got} == {k for k, _ in one}


def test_window_and_exclude_loop_over_the_window(router, listener, small):
    """--start/--end cut a window of control time, --exclude drops keys; --loop repeats
    exactly the window."""
    ln = listener("h6")
    sel = Selection(exclude=("*/health/*", "*/rotor"), start_s=0.010, end_s=0.020)
    res = replay(
        small, rate=None, hand_id="h6", connect=router, selection=sel, loop=True, max_passes=2
    )
    rec = open_recording(small)
    one = [
        (keys.rehome(k, "h6"), data)
        for k, t, _, data in rec.messages()
        if 10_000_000 <= t < 20_000_000 and "/health/" not in k and not k.endswith("/rotor")
    ]
    assert one and res.passes == 2 and res.messages == 2 * len(one)
    assert ln.wait(2 * len(one)) == one * 2


def test_rate_keeps_relative_timing(router, small):
    # 40 ticks = 40 ms of control time (verdict at 40 ms): 1x takes >= 40 ms, 0.25x >= 160 ms
    rec = open_recording(small)
    span = (rec.end_ns - rec.start_ns) / 1e9
    t = time.monotonic()
    r1 = replay(small, rate=1.0, hand_id="h6", connect=router, progress=False)
    wall1 = time.monotonic() - t
    r2 = replay(small, rate=0.25, hand_id="h6", connect=router, progress=False)
    assert r1.elapsed_s >= span * 0.95 and r2.elapsed_s >= span / 0.25 * 0.95
    assert r2.elapsed_s < span / 0.25 + 2.0 and wall1 < span + 5.0
    fast = replay(small, rate=None, hand_id="h6", connect=router, progress=False)
    assert fast.elapsed_s < r2.elapsed_s


def test_progress_line(router, small, tmp_path):
    out = tmp_path / "err.txt"
    with open(out, "w") as f:
        replay(small, rate=None, hand_id="h6", connect=router, progress=True, stream=f)
    text = out.read_bytes().decode()
    assert "\r" in text and "100.0%" in text and "msgs" in text and text.endswith("\n")


def test_no_router_is_a_clear_error(small):
    port = free_port()
    with pytest.raises(RecordingError, match=r"cannot open a Zenoh session.*router"):
        replay(small, connect=f"tcp/127.0.0.1:{port}", connect_timeout_s=0.5, progress=False)


def test_ctrl_c_exits_130_and_closes(router, listener, small):
    ln = listener("h4")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "qddhand.recorder.cli",
            "replay",
            str(small),
            "--loop",
            "--hand-id",
            "h4",
            "--connect",
            router,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert len(ln.wait(50, timeout_s=20)) >= 50, "replay did not start publishing"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 130, err
    assert "interrupted after" in out and "under hand h4" in out
    assert "Traceback" not in err
