"""A recorded lockstep loop says nothing before its own session sees the recorder: physics'
barrier seeing the recorder's token says nothing of the other sessions, and a coordinator's
tick-0 command, state and events once went unrecorded in a two-hand run (CI,
test_each_hand_hears_only_its_own). Seeing the token means the recorder's subscription, declared
before it, is known there too. The same holds for the lockstep nodes that read its outputs
(a board's tick-0 reading lost to the coordinator stalled a four-finger press for 10 s):
the loop waits for their tokens too, from the graph (Graph.readers)."""

from __future__ import annotations

import threading

from helpers import client, standalone_router

from qddhand.proto import keys
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import resolve
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.log import service_log
from qddhand.services.shell.node import Node
from qddhand.services.shell.topology import service_graph


class _Silent(Node):
    """No inputs; notes when it starts and steps."""

    inputs = ()
    period_ticks = 1
    steps = None
    ends_with = ""
    stop_ends_session = False

    def __init__(self, seen: list[str], recorder: threading.Event) -> None:
        self.seen, self.recorder = seen, recorder

    def start(self, tick) -> None:
        self.seen.append("start after the recorder" if self.recorder.is_set() else "start")

    def step(self, tick) -> str:
        return "running"


def test_a_lockstep_loop_starts_once_the_recorder_is_up_and_may_lose_it(hand_id, tmp_path):
    with standalone_router(tmp_path / "router.log") as port:
        env = {"QDD_CONNECT": f"tcp/127.0.0.1:{port}", "QDD_HAND_ID": hand_id}
        cfg = resolve("coordinator", env={**env, "QDD_STARTUP_TIMEOUT_S": "20"})
        assert cfg.record and cfg.clock == "lockstep"
        log = service_log(cfg.name, "error")
        with Bus(cfg, log) as bus:
            seen: list[str] = []
            up = threading.Event()
            driver = Driver(bus, log, _Silent(seen, up), 0.001, 50)
            done = threading.Event()
            threading.Thread(target=lambda: (driver.run(), done.set()), daemon=True).start()
            readers = service_graph("", (), 2).readers("coordinator")
            assert readers == ["foc0", "foc1"]  # the boards read its commands
            with client(port) as others:
                live = others.liveliness()
                tokens = [live.declare_token(keys.alive(hand_id, n)) for n in readers]
                assert not done.wait(1.0), "the loop ran before the recorder was up"
                up.set()
                tokens.append(live.declare_token(keys.alive(hand_id, "recorder")))
                assert done.wait(15), "the loop did not run once the recorder was up"
                for token in tokens:
                    token.undeclare()
            assert seen == ["start after the recorder"]
            assert "recorder" not in bus.watched  # its loss later stops no loop
