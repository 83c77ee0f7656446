"""How a recording ends after its services: a run that comes and goes between two looks of
the recorder still ends it (its services are known by what the liveliness callback saw, not
by what the recorder's loop happened to see alive: a 0.2 s lockstep press under SCHED_FIFO,
the niced recorder starved, left it waiting for good), and a backlog still queued when they
have gone is recorded in full before the grace for a verdict starts."""

from __future__ import annotations

import threading

import zenoh
from helpers import client, standalone_router, wait_for

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import service
from qddhand.recorder.reader import open_recording
from qddhand.recorder.service import QUEUE, _record, watched
from qddhand.recorder.writer import SessionWriter
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import resolve
from qddhand.services.shell.log import service_log
from qddhand.services.shell.topology import service_graph


def _gone_run(hand_id: str, tmp_path, backlog: int = 0):
    """A run whose services come and go, with ``backlog`` rotor states and then its verdict
    queued at the recorder, before the recorder's loop first looks; the loop's outcome and
    the recording."""
    services = watched(service_graph("", (), 2))
    verdict = m.Verdict(
        tick=200, t_ns=200_000_000, scenario="press", passed=True, reason="ok", metrics={}
    )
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
                rotor = stack.declare_publisher(
                    keys.rotor(hand_id), congestion_control=zenoh.CongestionControl.BLOCK
                )
                for k in range(backlog):
                    state = m.RotorState(k, k * 1_000_000, ((0.0, 0.0),) * 2, ((0.0, 0.0),) * 2)
                    rotor.put(state.encode())
                stack.put(keys.verdict(hand_id), verdict.encode())
                for t in tokens:
                    t.undeclare()
                wait_for(lambda: not bus.alive & services, 10, "the tokens gone")
            # the whole run is over before the recorder's loop first looks
            result: list = []
            path = tmp_path / "gone.mcap"
            with SessionWriter(path, {"session": {}}) as w:
                loop = threading.Thread(
                    target=lambda: result.append(
                        _record(cfg, bus, service_log(cfg.name, "error"), sub, w, services=services)
                    ),
                    daemon=True,
                )
                loop.start()
                loop.join(30)
                assert not loop.is_alive(), (
                    "the recorder waits for services that have come and gone"
                )
            sub.undeclare()
    return result, verdict, open_recording(path)


def test_services_gone_before_the_first_look_end_the_recording(hand_id, tmp_path):
    result, verdict, _ = _gone_run(hand_id, tmp_path)
    assert result == [verdict.to_dict()]


def test_a_backlog_left_by_gone_services_is_recorded_before_the_grace_starts(
    hand_id, tmp_path, monkeypatch
):
    # no grace and no drain at all: only the rule "the queue empty once first" keeps the
    # backlog (five batches), the verdict behind it included
    monkeypatch.setattr(service, "GRACE_S", 0.0)
    monkeypatch.setattr(service, "DRAIN_S", 0.0)
    n = 5 * service.BATCH
    result, verdict, rec = _gone_run(hand_id, tmp_path, backlog=n)
    assert result == [verdict.to_dict()]
    assert sum(1 for _ in rec.messages([keys.rotor(hand_id)])) == n
