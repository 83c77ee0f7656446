"""A run that comes and goes between two looks of the recorder still ends its recording: its
services are known by what the liveliness callback saw, not by what the recorder's loop
happened to see alive (a 0.2 s lockstep press under SCHED_FIFO, the niced recorder starved,
left it waiting for good)."""

from __future__ import annotations

import threading

import zenoh
from helpers import client, standalone_router, wait_for

from proto import keys
from proto import messages as m
from recorder.service import QUEUE, _record, watched
from recorder.writer import SessionWriter
from services.shell.bus import Bus
from services.shell.config import resolve
from services.shell.log import service_log


def test_services_gone_before_the_first_look_end_the_recording(hand_id, tmp_path):
    services = watched(2)
    with standalone_router(tmp_path / "router.log") as port:
        env = {"QDD_CONNECT": f"tcp/127.0.0.1:{port}", "QDD_HAND_ID": hand_id}
        cfg = resolve("recorder", env=env)
        with Bus(cfg, service_log(cfg.name, "error")) as bus:
            sub = bus.session.declare_subscriber(
                keys.everything(hand_id), zenoh.handlers.FifoChannel(QUEUE)
            )
            bus.watch(services)
            with client(port) as stack:
                tokens = [
                    stack.liveliness().declare_token(keys.alive(hand_id, s)) for s in services
                ]
                wait_for(lambda: services <= bus.seen, 10, "the tokens at the recorder")
                verdict = m.Verdict(
                    tick=200,
                    t_ns=200_000_000,
                    scenario="press",
                    passed=True,
                    reason="ok",
                    metrics={},
                )
                stack.put(keys.verdict(hand_id), verdict.encode())
                for t in tokens:
                    t.undeclare()
                wait_for(lambda: not bus.alive & services, 10, "the tokens gone")
            # the whole run is over before the recorder's loop first looks
            result: list = []
            with SessionWriter(tmp_path / "short.mcap", {"session": {}}) as w:
                loop = threading.Thread(
                    target=lambda: result.append(
                        _record(cfg, bus, service_log(cfg.name, "error"), sub, w, services=services)
                    ),
                    daemon=True,
                )
                loop.start()
                loop.join(10)
                assert not loop.is_alive(), (
                    "the recorder waits for services that have come and gone"
                )
            assert result == [verdict.to_dict()]
            sub.undeclare()
