"""A participant's lost liveliness, on a real router: its last message, arriving after the
removal of its token (Zenoh sends declarations ahead of data), is still taken by a blocked
wait; only a wait that is still blocked LOSS_GRACE_S after the loss fails."""

from __future__ import annotations

import threading
import time

import pytest
from helpers import client, standalone_router, wait_for

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.services.errors import ParticipantLost
from qddhand.services.shell.bus import LOSS_GRACE_S, Bus
from qddhand.services.shell.config import resolve
from qddhand.services.shell.log import service_log


def test_a_message_sent_after_its_senders_loss_is_taken_then_the_wait_fails(hand_id, tmp_path):
    cmd = m.TorqueCommand(tick=5, t_ns=5_000_000, finger=0, torque_nm=(0.1, -0.1), arm=True)
    with standalone_router(tmp_path / "router.log") as port:
        env = {"QDD_CONNECT": f"tcp/127.0.0.1:{port}", "QDD_HAND_ID": hand_id}
        cfg = resolve("foc", env=env, finger=0)
        with Bus(cfg, service_log(cfg.name, "error")) as bus, client(port) as coordinator:
            box = bus.inbox(keys.command(hand_id, 0), m.TorqueCommand, sources=["coordinator"])
            token = coordinator.liveliness().declare_token(keys.alive(hand_id, "coordinator"))
            pub = coordinator.declare_publisher(keys.command(hand_id, 0))
            wait_for(lambda: "coordinator" in bus.alive, 10, "the coordinator's token")
            wait_for(lambda: pub.matching_status.matching, 10, "the board's inbox")
            got: list = []
            waiter = threading.Thread(target=lambda: got.append(_get(box)), daemon=True)
            waiter.start()
            wait_for(lambda: box.waiting_since is not None, 10, "the board blocked in its wait")
            undeclared_s = time.monotonic()
            token.undeclare()
            wait_for(lambda: "coordinator" in bus.lost, 10, "the loss")
            pub.put(cmd.encode())  # the last command, after the token's removal
            waiter.join(timeout=10)
            assert got == [cmd]
            with pytest.raises(ParticipantLost, match="coordinator vanished"):
                box.get()  # nothing more comes: fails once the grace is over
            assert time.monotonic() - undeclared_s >= LOSS_GRACE_S
            pub.undeclare()


def _get(box):
    try:
        return box.get()
    except ParticipantLost as e:
        return e
