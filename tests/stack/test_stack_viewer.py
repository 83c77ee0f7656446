"""`qddhand view` (recorder/viewer.py): a Foxglove WebSocket client during a real run sees what
was published on Zenoh; a busy port and a silent hand are one `error:` line each."""

from __future__ import annotations

import contextlib
import itertools
import json
import re
import socket
import time

import jsonschema
import msgspec
import pytest
import zenoh
from foxglove_client import FoxgloveClient
from helpers import (
    client_when_up,
    qddhand,
    standalone_router,
    start_run,
    wait_for,
)
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus

from qddhand.launcher import free_port
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.viewer import Throttle

pytestmark = pytest.mark.stack

HAND_PARTS = ("link1", "link2", "tip")


def connect_when_serving(port: int, timeout_s: float = 30) -> FoxgloveClient:
    def attempt():
        try:
            return FoxgloveClient(port, timeout_s=2)
        except (OSError, InvalidHandshake):
            return None

    return wait_for(attempt, timeout_s, f"a Foxglove server on port {port}", interval_s=0.1)


def one_error_line(out: str) -> str:
    assert "Traceback" not in out, out
    errors = [ln for ln in out.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, out
    return errors[0]


def test_throttle_admits_one_sample_per_period_per_stream() -> None:
    t = Throttle(100.0)  # 10 ms
    assert [t.admit("a", ns) for ns in (0, 5_000_000, 9_999_999, 10_000_000)] == [
        True,
        False,
        False,
        True,
    ]
    assert t.admit("b", 10_000_001)  # streams apart
    assert all(Throttle(0).admit("a", 0) for _ in range(3))  # 0: no limit


def test_a_foxglove_client_sees_the_run_as_published_on_zenoh(hand_id, port, tmp_path) -> None:
    """`qddhand run --view`: negotiate, server info, advertisements, subscribe to /scene and
    finger 0's encoder; every encoder message equals the payload published at its tick."""
    view_port = free_port()
    enc_key = keys.encoder(hand_id, 0)
    run = qddhand(
        "run",
        "press",
        "--hand-id",
        hand_id,
        "--port",
        str(port),
        "--log-dir",
        str(tmp_path / "logs"),
        "--no-record",
        "--set",
        "duration_s=3",
        "--view",
        "--view-port",
        str(view_port),
    )
    published: dict[int, dict] = {}  # tick -> finger 0's reading as published (msgpack map)
    truths: list[m.GroundTruth] = []
    truth_wall_ns: list[int] = []  # when each came
    got: dict[str, list] = {"/scene": [], enc_key: []}
    try:
        # the launcher starts the stack once the viewer serves; the test's Zenoh session
        # meanwhile (encoder readings of every tick, on either key)
        fox = connect_when_serving(view_port)
        zs = client_when_up(port)
        try:

            def on_encoder(s: zenoh.Sample) -> None:
                wire = msgspec.msgpack.decode(s.payload.to_bytes())
                published[wire["tick"]] = wire

            zs.declare_subscriber(f"{enc_key}/**", on_encoder)
            zs.declare_subscriber(
                keys.truth(hand_id),
                lambda s: (
                    truths.append(m.GroundTruth.decode(s.payload.to_bytes())),
                    truth_wall_ns.append(time.time_ns()),
                ),
            )
            with fox:
                assert fox.subprotocol == "foxglove.sdk.v1"
                assert fox.receive(5) is None  # server info, always first
                assert fox.server_info["op"] == "serverInfo"
                assert fox.server_info["name"] == f"qddhand {hand_id}"
                fox.wait_channels(["/scene", enc_key], 60)
                fox.subscribe("/scene", enc_key)
                deadline = time.monotonic() + 60
                with contextlib.suppress(ConnectionClosed):  # the run ended: the viewer stops
                    while time.monotonic() < deadline and (
                        len(got["/scene"]) < 20 or len(got[enc_key]) < 50
                    ):
                        msg = fox.receive(1.0)
                        if msg is not None:
                            got[msg.topic].append(msg)
        finally:
            zs.close()
        out, _ = run.communicate(timeout=120)
    finally:
        run.kill()
        run.wait()
    assert run.returncode == 0, out

    ch = fox.channels[enc_key]
    assert (ch["encoding"], ch["schemaEncoding"]) == ("json", "jsonschema"), ch
    schema = json.loads(ch["schema"])
    scene = fox.channels["/scene"]
    assert (scene["schemaName"], scene["encoding"]) == ("foxglove.SceneUpdate", "json")

    readings = got[enc_key]
    assert len(readings) >= 50, len(readings)
    for msg in readings:
        jsonschema.validate(msg.data, schema)
        assert msg.data == published[msg.data["tick"]], msg.data["tick"]  # what Zenoh carried
    ticks = [msg.data["tick"] for msg in readings]
    assert ticks == sorted(set(ticks))
    # log time: the receive wall clock, at most view_max_hz (100) per stream
    now_ns = time.time_ns()
    times = [msg.log_time_ns for msg in readings]
    assert all(0 < now_ns - t < 120e9 for t in times)
    assert min(b - a for a, b in itertools.pairwise(times)) >= 10_000_000

    scenes = got["/scene"]
    assert len(scenes) >= 20, len(scenes)
    wanted = {"palm", *(f"finger{f}/{p}" for f in (0, 1) for p in HAND_PARTS)}
    wanted |= {f"object/{o.name}" for o in truths[-1].objects}
    for msg in scenes:
        assert wanted <= {e["id"] for e in msg.data["entities"]}, msg.data["entities"]
    span_s = (scenes[-1].log_time_ns - scenes[0].log_time_ns) * 1e-9
    scene_hz = (len(scenes) - 1) / span_s
    # about 30 Hz: never more (the throttle), and as many as physics' own pace allows (a
    # loaded hour slows physics, and the viewer must never hold it up): at least 2/3 of
    # min(30 Hz, the ground truth's rate over the same time, on physics' clock)
    truth_hz = (len(truths) - 1) / ((truths[-1].t_ns - truths[0].t_ns) * 1e-9)
    wall_rtf = (truths[-1].t_ns - truths[0].t_ns) / (truth_wall_ns[-1] - truth_wall_ns[0])
    assert scene_hz <= 31, (len(scenes), span_s)
    assert scene_hz >= 2 / 3 * min(30.0, truth_hz * wall_rtf), (scene_hz, truth_hz, wall_rtf)

    log = (tmp_path / "logs" / "viewer.log").read_text()
    assert 'msg="bridged" rejected=0' in log, log  # stopped by the launcher, cleanly


def test_a_client_offering_only_the_old_subprotocol_is_refused(tmp_path, hand_id) -> None:
    """foxglove-sdk serves the protocol as foxglove.sdk.v1 only: an older client that offers
    foxglove.websocket.v1 alone gets HTTP 400 (what docs/how-to tells Lichtblick users)."""
    view_port = free_port()
    with standalone_router(tmp_path / "router.log") as port:
        connect = ("--connect", f"tcp/127.0.0.1:{port}")
        args = ("view", *connect, "--port", str(view_port), "--wait-s", "30")
        view = qddhand(*args, env={"QDD_HAND_ID": hand_id})
        try:
            connect_when_serving(view_port).close()
            with pytest.raises(InvalidStatus, match="400"):
                FoxgloveClient(view_port, timeout_s=5, subprotocols=("foxglove.websocket.v1",))
        finally:
            view.terminate()
            out, _ = view.communicate(timeout=30)
    assert view.returncode == 0, out  # SIGTERM: a clean stop


def test_the_viewer_shows_a_replay(press_recording, tmp_path, hand_id) -> None:
    """`qddhand replay` under a hand id, `qddhand view` on that id: the recorded truth,
    its tick and t_ns as recorded, and the scene drawn from it."""
    env = {"QDD_HAND_ID": hand_id}
    view_port = free_port()
    with standalone_router(tmp_path / "router.log", env=env) as port:
        connect = ("--connect", f"tcp/127.0.0.1:{port}")
        scene = ("--from", str(press_recording))  # the recording's own hand and scenario
        view = qddhand(
            "view", *connect, *scene, "--port", str(view_port), "--wait-s", "60", env=env
        )
        try:
            with connect_when_serving(view_port) as fox:
                replay = qddhand("replay", str(press_recording), "--hand-id", hand_id, *connect)
                try:
                    truth = keys.truth(hand_id)
                    fox.wait_channels(["/scene", truth], 60)
                    fox.subscribe("/scene", truth)
                    got: dict[str, list] = {"/scene": [], truth: []}
                    deadline = time.monotonic() + 60
                    while time.monotonic() < deadline and min(map(len, got.values())) < 10:
                        msg = fox.receive(1.0)
                        if msg is not None:
                            got[msg.topic].append(msg)
                finally:
                    replay.kill()
                    replay.wait()
        finally:
            view.terminate()
            out, _ = view.communicate(timeout=30)
    assert view.returncode == 0, out
    counts = {k: len(v) for k, v in got.items()}
    assert min(counts.values()) >= 10, (counts, fox.statuses, out)
    for msg in got[truth]:  # the recorded stamps: control time of a lockstep run
        assert msg.data["t_ns"] == msg.data["tick"] * 1_000_000, msg.data
    for msg in got["/scene"]:
        ids = {e["id"] for e in msg.data["entities"]}
        assert {"palm", "finger0/tip", "finger1/tip", "object/scale"} <= ids, ids


def test_a_busy_port_is_one_error_line(tmp_path, hand_id) -> None:
    with socket.socket() as busy, standalone_router(tmp_path / "router.log") as port:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        connect = ("--connect", f"tcp/127.0.0.1:{port}")
        view = qddhand("view", *connect, "--port", str(taken), env={"QDD_HAND_ID": hand_id})
        out, _ = view.communicate(timeout=60)
        assert view.returncode == 2, out
        line = one_error_line(out)
        assert f"cannot serve Foxglove on 127.0.0.1:{taken}" in line, line
        assert "in use" in line, line
        # and through the launcher: the stack does not start
        run = qddhand(
            "run",
            "press",
            "--hand-id",
            hand_id,
            "--no-record",
            "--log-dir",
            str(tmp_path / "logs"),
            "--view",
            "--view-port",
            str(taken),
        )
        out, _ = run.communicate(timeout=60)
    assert run.returncode == 2, out
    line = one_error_line(out)
    assert f"cannot serve Foxglove on 127.0.0.1:{taken}" in line, line
    assert "choose another --view-port" in line, line
    assert not (tmp_path / "logs").exists()  # refused before anything started


def test_a_silent_hand_is_one_error_line(tmp_path, hand_id) -> None:
    """Nothing from hand `nope` within --wait-s: the error names the hands alive there (here
    the router's own, which runs under the test's hand id)."""
    env = {"QDD_HAND_ID": hand_id}
    with standalone_router(tmp_path / "router.log", env=env) as port:
        connect = ("--connect", f"tcp/127.0.0.1:{port}")
        args = ("view", "--hand-id", "nope", *connect, "--port", str(free_port()), "--wait-s", "1")
        view = qddhand(*args, env=env)
        out, _ = view.communicate(timeout=60)
    assert view.returncode == 2, out
    line = one_error_line(out)
    assert line == (
        f"error: no messages from hand nope on tcp/127.0.0.1:{port} within 1 s; "
        f"hands with services alive there: {hand_id} (is the hand id right?)"
    ), line


def test_the_secured_viewer_reads_as_its_read_only_identity(
    hand_id, port, tmp_path, credentials
) -> None:
    """Secure profile: the viewer authenticates as `viewer` and receives every stream; the
    router's ACL gives that identity no right to put, declare a token or query."""
    secure = ("--profile", "secure", "--certs", str(credentials))
    view = ("--view", "--view-port", str(free_port()))
    run = start_run(hand_id, port, tmp_path, *secure, "--no-record", *view)
    out, _ = run.communicate(timeout=120)
    assert run.returncode == 0, out
    log = (tmp_path / "viewer.log").read_text()
    bridged = re.search(r'msg="bridged" rejected=(\d+) received=(\d+) forwarded=(\d+)', log)
    assert bridged, log
    rejected, received, forwarded = map(int, bridged.groups())
    # no Foxglove client here: what it receives is not decoded, let alone forwarded
    assert rejected == 0 and received > 1000 and forwarded < 100, bridged.group(0)
    # the router's ACL decisions for the viewer's session: it may not write in any way
    router = (tmp_path / "router.log").read_text().splitlines()
    mine = [ln for ln in router if "+CertCommonName(viewer)+" in ln]
    for what in ("Put", "Declare/Undeclare Liveliness Token", "Query"):
        assert any(f"is unauthorized to {what} (ingress) on hand/{hand_id}" in ln for ln in mine), (
            what
        )
