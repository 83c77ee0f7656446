"""Self-describing user messages (issue 27): a user's own message type on a key outside the
built-in contract, its schema served by its publisher (services.shell.schemas), recorded
like a built-in stream (recorder.user_streams) and read back by every recording tool."""

from __future__ import annotations

import io
import json
import math
import subprocess
import threading
import time

import jsonschema
import msgpack
import pytest
import zenoh
from helpers import client, qddhand, qddhand_done, standalone_router, wait_for
from mcap.reader import make_reader

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.proto.fields import Array, Bool, Float, Int, Str, StrMap, vec
from qddhand.proto.message import T_NS, TICK, field, message
from qddhand.recorder import format as fmt
from qddhand.recorder.foxglove_export import export_foxglove
from qddhand.recorder.reader import open_recording
from qddhand.recorder.replay import replay
from qddhand.recorder.tools import digest, export_csv, info
from qddhand.recorder.user_streams import UserStreams
from qddhand.recorder.writer import SessionWriter
from qddhand.services.shell.schemas import (
    SchemaAnswer,
    SchemaClient,
    parse_reply,
    schema_reply,
    serve_schema,
    user_type,
)

SUFFIX = "slip/estimate"


@message("slip_estimate", version=1)
class SlipEstimate:
    """A user's slip estimate per finger."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    slip: tuple[float, float] = field(vec(2), "slip speed per finger, m/s")
    sliding: bool = field(Bool())
    method: str = field(Str(16, ("kalman", "threshold")))
    votes: tuple[int, ...] = field(Array(Int(0, 10), max_len=4))
    extra: dict = field(StrMap(Float()))


def slip(k: int, **kw) -> SlipEstimate:
    base = dict(
        tick=k,
        t_ns=k * 1_000_000,
        slip=(0.001 * k, -0.5),
        sliding=k % 2 == 0,
        method="kalman",
        votes=(1, 2),
        extra={"gain": 0.5},
    )
    return SlipEstimate(**{**base, **kw})


def wire(**changes) -> bytes:
    d = slip(3).to_wire()
    for k, v in changes.items():
        if v is KeyError:
            d.pop(k)
        else:
            d[k] = v
    return msgpack.packb(d)


@pytest.fixture(scope="module")
def user_cls():
    return parse_reply(schema_reply(SlipEstimate, SUFFIX), SUFFIX)


# -- the keys --------------------------------------------------------------------------------
def test_schema_keys_are_outside_every_stream_subscription():
    key = keys.schema("h0", SUFFIX)
    assert key == "hand/h0/@schema/slip/estimate"
    assert keys.schema_of(keys.user_stream("h0", SUFFIX)) == key
    assert keys.schema_all("h0") == "hand/h0/@schema/**"
    ke = zenoh.KeyExpr(key)
    assert not zenoh.KeyExpr(keys.everything("h0")).intersects(ke)  # the recorder's, viewer's
    assert zenoh.KeyExpr(keys.schema_all("h0")).intersects(ke)


@pytest.mark.parametrize(
    "suffix",
    ["rotor", "finger/0/encoder", "health/foc0", "control", "alive/x", "finger/0/applied",
     "a/*", "a/**", "@x", "", "a//b", "x/encoder/between", "a/" * 9 + "b", "x" * 129],
)  # fmt: skip
def test_user_suffixes_of_the_contract_or_not_keys_are_refused(suffix):
    with pytest.raises(ProtoError):
        keys.schema("h0", suffix)


# -- the generic validator -----------------------------------------------------------------
def test_a_user_type_decodes_what_its_declaration_encodes(user_cls):
    msg = slip(4)
    got = user_cls.decode(msg.encode())
    assert (got.NAME, got.VERSION, fmt.schema_name(user_cls)) == (
        "slip_estimate",
        1,
        "qddhand.slip_estimate",
    )
    assert got.to_dict() == msg.to_dict() and got.to_wire() == msg.to_wire()
    assert got.slip == (0.004, -0.5) and got["method"] == "kalman" and got.tick == 4
    assert got.encode() == msg.encode()
    assert user_cls.json_schema() == SlipEstimate.json_schema()
    with pytest.raises(AttributeError):
        got.tick = 5  # read-only
    with pytest.raises(TypeError):
        got.extra["gain"] = 1.0  # type: ignore[index]


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "must be a msgpack map"),
        (wire(v=2), "unsupported schema version 2"),
        (wire(v=True), "unsupported schema version True"),
        (wire(v=KeyError), "unsupported schema version None"),
        (wire(tick=1.0), "tick: must be an integer"),
        (wire(t_ns=-1), "t_ns: must be an integer"),
        (wire(sliding=KeyError), "sliding: missing field"),
        (wire(bogus=1), "bogus: unknown field"),
        (wire(slip=[math.nan, 0.0]), "slip[0]: must be finite"),
        (wire(slip=[math.inf, 0.0]), "slip[0]: must be finite"),
        (wire(slip=[0.0]), "slip: must have 2 to 2 items"),
        (wire(slip=[0.0, "x"]), "slip[1]: must be a number"),
        (wire(slip=[2e12, 0.0]), "slip[0]: must be within"),
        (wire(sliding=1), "sliding: must be a boolean"),
        (wire(method="guess"), "method: must be one of"),
        (wire(votes=[1] * 5), "votes: must have 0 to 4 items"),
        (wire(votes=[11]), "votes[0]: must be within [0, 10]"),
        (wire(votes=[True]), "votes[0]: must be an integer"),
        (wire(extra={"g": math.nan}), "extra.g: must be finite"),
        (wire(extra=[1]), "extra: must be a map"),
        (b"\x80" + b"\x00" * 20000, "exceeds"),
    ],
)
def test_the_generic_validator_refuses_what_the_schema_does(user_cls, payload, why):
    with pytest.raises(ProtoError, match=r"^SlipEstimate") as e:
        user_cls.decode(payload)
    assert why in str(e.value)
    with pytest.raises(ProtoError):  # the declaration's own decoder agrees
        SlipEstimate.decode(payload)


def _schema(**changes):
    s = SlipEstimate.json_schema()
    for k, v in changes.items():
        if v is KeyError:
            s.pop(k)
        else:
            s[k] = v
    return s


def _props(**changes):
    p = SlipEstimate.json_schema()["properties"]
    p.update(changes)
    return p


@pytest.mark.parametrize(
    ("name", "version", "schema", "why"),
    [
        ("Slip", 1, _schema(), "name must match"),
        ("s" * 65, 1, _schema(), "name must match"),
        ("encoder", 1, _schema(), "a built-in message's name"),
        ("slip", 0, _schema(), "version must be an integer >= 1"),
        ("slip", True, _schema(), "version must be an integer >= 1"),
        ("slip", 2, _schema(), "properties.v must be"),
        ("slip", 1, [], "must be a JSON object"),
        ("slip", 1, _schema(type="array"), "of type object"),
        ("slip", 1, _schema(properties=KeyError), "properties and required"),
        ("slip", 1, _schema(required=KeyError), "properties and required"),
        ("slip", 1, _schema(additionalProperties=True), "refuse additional properties"),
        ("slip", 1, _schema(required=["tick", "v"]), "t_ns must be required"),
        ("slip", 1, _schema(properties=_props(tick={"type": "number"})), "tick must be an int"),
        ("slip", 1, _schema(properties=_props(x={"type": "null"})), "type must be one of"),
        ("slip", 1, _schema(properties=_props(x={})), "type must be one of"),
        (
            "slip",
            1,
            _schema(properties=_props(x={"type": "string", "pattern": "a+"})),
            "keyword 'pattern' is not supported",
        ),
        ("slip", 1, _schema(properties=_props(x={"type": "array"})), "give its items' schema"),
        ("slip", 1, _schema(required=[*_schema()["required"], "nope"]), "not in properties"),
        (
            "slip",
            1,
            _schema(properties=_props(x={"type": "object", "additionalProperties": True})),
            "an open object is not validated",
        ),
        (
            "slip",
            1,
            _schema(properties=_props(x={"type": "integer", "minimum": "0"})),
            "minimum must be a finite number",
        ),
    ],
)
def test_a_schema_the_validator_cannot_honour_is_refused(name, version, schema, why):
    with pytest.raises(ProtoError) as e:
        user_type(name, version, schema)
    assert why in str(e.value)


@pytest.mark.parametrize(
    ("reply", "why"),
    [
        (b"not json", "not JSON"),
        (b"[]", "must be an object"),
        (json.dumps({"name": "slip_estimate", "version": 1}).encode(), "must be an object"),
        (
            json.dumps({**json.loads(schema_reply(SlipEstimate, SUFFIX)), "extra": 1}).encode(),
            "must be an object",
        ),
        (schema_reply(SlipEstimate, "other/key"), "is for key 'other/key'"),
        (b" " * 70000, "exceeds"),
    ],
)
def test_a_bad_schema_reply_is_refused(reply, why):
    with pytest.raises(ProtoError) as e:
        parse_reply(reply, SUFFIX)
    assert why in str(e.value)


# -- the writer and the reading tools --------------------------------------------------------
def _session(path, hand_id="h0"):
    return SessionWriter(
        path,
        {
            "session": {"scenario": "press", "seed": 0, "clock": "lockstep", "hand_id": hand_id},
            "hand_params": {"n1": 2.57},
        },
        [("press.toml", b'name = "press"\n')],
    )


def _user_file(path, user_cls, n=20):
    """A finished recording with rotor states and ``n`` user messages (and one invalid)."""
    key = keys.user_stream("h0", SUFFIX)
    with _session(path) as w:
        w.register(key, user_cls)
        for k in range(n):
            rotor = m.RotorState(k, k * 1_000_000, ((0.0, 0.0),) * 2, ((0.0, 0.0),) * 2)
            assert w.record(keys.rotor("h0"), rotor.encode(), time.time_ns(), None) == ""
            assert w.record(key, slip(k).encode(), time.time_ns(), None) == ""
        assert "unknown field" in w.record(key, wire(bogus=1), time.time_ns(), None)
        assert "outside the wire contract" in w.record(
            "hand/h0/no/schema", slip(1).encode(), time.time_ns(), None
        )
        w.finish({})
    return key


def test_a_user_stream_is_recorded_and_read_like_a_built_in_one(tmp_path, user_cls):
    path = tmp_path / "user.mcap"
    key = _user_file(path, user_cls)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    (ch,) = [c for c in summary.channels.values() if c.topic == key]
    schema = summary.schemas[ch.schema_id]
    assert (ch.message_encoding, schema.encoding, schema.name) == (
        fmt.MESSAGE_ENCODING,
        fmt.SCHEMA_ENCODING,
        "qddhand.slip_estimate",
    )
    assert json.loads(schema.data) == SlipEstimate.json_schema()
    rec = open_recording(path)
    info_ = rec.channels[key]
    assert (info_.user, info_.count, info_.schema_name) == (True, 20, "qddhand.slip_estimate")
    assert rec.user_channels == [key] and not rec.channels[keys.rotor("h0")].user
    got = [msg for _, _, msg in rec.decoded([key])]
    assert [g.to_dict() for g in got] == [slip(k).to_dict() for k in range(20)]
    stats = rec.metadata[fmt.RECEIVE_STATS]
    assert (stats[key]["count"], stats[key]["rejected"]) == (20, 1)
    assert (stats["hand/h0/no/schema"]["count"], stats["hand/h0/no/schema"]["rejected"]) == (0, 1)

    text = info(path)
    (line,) = [ln for ln in text.splitlines() if key in ln]
    assert "qddhand.slip_estimate" in line and " 20 " in line and line.endswith("user")
    assert len(digest(path)) == 64

    files = export_csv(path, tmp_path / "csv")
    (csv_file,) = [p for p in files if p.name == "slip_estimate.csv"]
    rows = csv_file.read_text().splitlines()
    assert rows[0].split(",")[:4] == ["tick", "t_ns", "slip.0", "slip.1"] and len(rows) == 21

    out = tmp_path / "fox.mcap"
    res = export_foxglove(path, out)
    assert key in res.topics
    _check_foxglove(out, key, 20)


def test_the_digest_covers_user_streams(tmp_path, user_cls):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _user_file(a, user_cls)
    _user_file(b, user_cls, n=19)
    assert digest(a) != digest(b)


def _check_foxglove(out, key, n):
    with open(out, "rb") as f:
        r = make_reader(f)
        msgs = [(s, c, json.loads(x.data)) for s, c, x in r.iter_messages(topics=[key])]
    assert len(msgs) == n
    schema, ch, first = msgs[0]
    assert (ch.message_encoding, schema.encoding, schema.name) == (
        "json",
        "jsonschema",
        "qddhand.slip_estimate",
    )
    spec = json.loads(schema.data)
    for _, _, d in msgs:
        jsonschema.validate(d, spec)
    assert first["v"] == 1 and first["method"] == "kalman"


def test_a_user_channel_with_a_refused_schema_is_skipped_with_a_note(tmp_path):
    path = tmp_path / "bad.mcap"
    bad = SlipEstimate.json_schema()
    bad["properties"]["x"] = {"type": "string", "pattern": "a+"}
    with _session(path) as w:
        sid = w.out.schema("qddhand.slip_estimate", fmt.SCHEMA_ENCODING, json.dumps(bad).encode())
        cid = w.out.channel("hand/h0/slip/estimate", sid)
        w.out.message(cid, 0, 0, slip(0).encode())
        rotor = m.RotorState(0, 0, ((0.0, 0.0),) * 2, ((0.0, 0.0),) * 2)
        w.record(keys.rotor("h0"), rotor.encode(), time.time_ns(), None)
        w.finish({})
    rec = open_recording(path)
    assert list(rec.channels) == [keys.rotor("h0")]
    assert any("user schema refused" in why and "pattern" in why for why in rec.skipped)
    assert "user schema refused" in info(path)


def test_a_foreign_channel_still_makes_the_file_no_recording(tmp_path):
    path = tmp_path / "foreign.mcap"
    with _session(path) as w:
        sid = w.out.schema("other.thing", fmt.SCHEMA_ENCODING, b"{}")
        w.out.channel("hand/h0/slip/estimate", sid)
        w.finish({})
    with pytest.raises(Exception, match="not a qddhand recording"):
        open_recording(path)


def test_register_refuses_a_built_in_key(tmp_path, user_cls):
    from qddhand.recorder.errors import RecordingError

    with _session(tmp_path / "x.mcap") as w, pytest.raises(RecordingError):
        w.register(keys.rotor("h0"), user_cls)


# -- parking: the recorder's side, without Zenoh ---------------------------------------------
class FakeAsker:
    def __init__(self) -> None:
        self.asked: list[str] = []
        self.answers: list[SchemaAnswer] = []

    @property
    def pending(self) -> int:
        return len(self.asked)

    def ask(self, key: str) -> bool:
        if key in self.asked:
            return False
        self.asked.append(key)
        return True

    def poll(self) -> list[SchemaAnswer]:
        out, self.answers = self.answers, []
        return out


def test_samples_are_parked_until_the_schema_then_recorded_in_order(tmp_path, user_cls):
    key, undeclared = "hand/h0/slip/estimate", "hand/h0/nobody/home"
    asker, refused, written = FakeAsker(), [], []
    with _session(tmp_path / "p.mcap") as w:
        users = UserStreams(w, asker, park=5, refused=lambda *a: refused.append(a))

        def write(k, payload, rx, pub):
            written.append(k)
            assert w.record(k, payload, rx, pub) == ""

        assert not users.parks(keys.rotor("h0"))
        for k in range(7):
            assert users.parks(key)
            why = users.take(key, slip(k).encode(), k, None)
            assert (why == "") == (k < 5), why  # 5 parked, 2 over the bound refused
            users.take(undeclared, b"\x80", k, None)
        assert asker.asked == [key, undeclared]  # asked once per key
        users.poll(write)
        assert written == []  # nothing answered yet: nothing written, nothing waited for
        asker.answers = [SchemaAnswer(key, user_cls), SchemaAnswer(undeclared, None, "no schema")]
        users.poll(write)
        assert written == [key] * 5 and not users.parks(key) and not users.parks(undeclared)
        assert refused == [(undeclared, 5, "no schema")]
        assert "no schema" in w.record(undeclared, b"\x80", 0, None)
        w.finish({})
    rec = open_recording(tmp_path / "p.mcap")
    assert [msg.tick for _, _, msg in rec.decoded([key])] == [0, 1, 2, 3, 4]
    stats = rec.metadata[fmt.RECEIVE_STATS]
    assert (stats[key]["count"], stats[key]["rejected"]) == (5, 2)
    assert (stats[undeclared]["count"], stats[undeclared]["rejected"]) == (0, 5 + 2 + 1)


def test_a_session_ending_while_a_schema_is_awaited_refuses_its_samples(tmp_path):
    asker = FakeAsker()
    with _session(tmp_path / "e.mcap") as w:
        users = UserStreams(w, asker)
        users.take("hand/h0/slow/one", slip(0).encode(), 0, None)
        calls = []
        users.settle(lambda *a: None, lambda: calls.append(1) or len(calls) < 3)
        assert users.refused == {"hand/h0/slow/one": "the session ended before its schema"}
        assert w.stats["hand/h0/slow/one"].rejected == 1 and len(calls) == 3


# -- Zenoh: the schema protocol and a recorder process ---------------------------------------
def test_schema_client_gets_a_served_schema_and_times_out_on_none(tmp_path, hand_id):
    with standalone_router(tmp_path / "router.log") as port, client(port) as a, client(port) as b:
        q = serve_schema(a, hand_id, SUFFIX, SlipEstimate)
        sc = SchemaClient(b, timeout_s=1.5)
        t0 = time.monotonic()
        assert sc.ask(keys.user_stream(hand_id, SUFFIX)) and sc.ask(f"hand/{hand_id}/none/here")
        assert not sc.ask(keys.user_stream(hand_id, SUFFIX))
        assert time.monotonic() - t0 < 0.2  # asking never waits
        got: dict[str, SchemaAnswer] = {}
        wait_for(lambda: got.update({x.key: x for x in sc.poll()}) or len(got) == 2, 5, "answers")
        ok = got[keys.user_stream(hand_id, SUFFIX)]
        assert ok.msg_type is not None and ok.msg_type.json_schema() == SlipEstimate.json_schema()
        none = got[f"hand/{hand_id}/none/here"]
        assert none.msg_type is None and "within 1.5 s" in none.why
        assert sc.pending == 0
        q.undeclare()


def _recorder(hand_id: str, port: int, path) -> subprocess.Popen:
    return qddhand(
        "service",
        "recorder",
        "--hand-id",
        hand_id,
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--record-path",
        str(path),
        "--scenario",
        "press",
        env={"QDD_HAND_ID": hand_id},
        start_new_session=True,
    )


def test_a_recorder_records_a_served_user_stream_and_refuses_an_undeclared_key(tmp_path, hand_id):
    path = tmp_path / "rec.mcap"
    user_key = keys.user_stream(hand_id, SUFFIX)
    undeclared = keys.user_stream(hand_id, "mystery/stream")
    n = 50
    with standalone_router(tmp_path / "router.log") as port:
        proc = _recorder(hand_id, port, path)
        try:
            with client(port) as s:
                alive = keys.alive(hand_id, "recorder")
                wait_for(
                    lambda: any(r.ok for r in s.liveliness().get(alive, timeout=0.5)),
                    30,
                    "the recorder's token",
                )
                tokens = [
                    s.liveliness().declare_token(keys.alive(hand_id, name))
                    for name in ("physics", "foc0", "foc1", "coordinator")
                ]
                q = serve_schema(s, hand_id, SUFFIX, SlipEstimate)
                pub = s.declare_publisher(
                    user_key, congestion_control=zenoh.CongestionControl.BLOCK
                )
                other = s.declare_publisher(
                    undeclared, congestion_control=zenoh.CongestionControl.BLOCK
                )
                for k in range(n):
                    pub.put(slip(k).encode())
                    other.put(slip(k).encode())
                    time.sleep(0.002)
                pub.put(wire(bogus=1))  # invalid: refused and counted
                verdict = m.Verdict(n, n * 1_000_000, "press", True, "ok", {})
                s.put(keys.verdict(hand_id), verdict.encode())
                time.sleep(0.5)  # the last samples reach the recorder before the tokens go
                for t in tokens:
                    t.undeclare()
                out, _ = proc.communicate(timeout=30)
                q.undeclare()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    assert proc.returncode == 0, out
    assert out.count("user stream refused") == 1, out

    rec = open_recording(path)
    ch = rec.channels[user_key]
    assert (ch.user, ch.count, ch.schema_name) == (True, n, "qddhand.slip_estimate")
    assert rec.schemas["qddhand.slip_estimate"] == SlipEstimate.json_schema()
    got = [msg.to_dict() for _, _, msg in rec.decoded([user_key])]
    assert got == [slip(k).to_dict() for k in range(n)]
    assert undeclared not in rec.channels
    stats = rec.metadata[fmt.RECEIVE_STATS]
    assert (stats[user_key]["count"], stats[user_key]["rejected"]) == (n, 1)
    assert (stats[undeclared]["count"], stats[undeclared]["rejected"]) == (0, n)
    assert rec.outcome == verdict.to_dict()

    def cli(*args: str) -> str:
        r = qddhand_done(*args, timeout_s=120)
        assert r.returncode == 0, r.stdout + r.stderr
        return r.stdout

    (line,) = [ln for ln in cli("info", str(path)).splitlines() if user_key in ln]
    assert "qddhand.slip_estimate" in line and f" {n} " in line
    assert len(cli("digest", str(path)).split()[0]) == 64
    out_csv = cli("export", str(path), "--csv", str(tmp_path / "csv"))
    assert "slip_estimate.csv" in out_csv
    rows = (tmp_path / "csv" / "slip_estimate.csv").read_text().splitlines()
    assert len(rows) == n + 1
    fox = tmp_path / "fox.mcap"
    cli("export", str(path), "--foxglove", "-o", str(fox))
    _check_foxglove(fox, user_key, n)

    # replay serves the recorded schema, under the new hand id too
    new_hand = hand_id + "r"
    with standalone_router(tmp_path / "router2.log") as port2, client(port2) as s2:
        done = threading.Event()
        res: list = []

        def run() -> None:
            res.append(
                replay(
                    path,
                    rate=None,
                    hand_id=new_hand,
                    connect=f"tcp/127.0.0.1:{port2}",
                    progress=False,
                    stream=io.StringIO(),
                    linger_s=3.0,
                )
            )
            done.set()

        threading.Thread(target=run, daemon=True).start()
        sc = SchemaClient(s2, timeout_s=2.5)
        sc.ask(keys.user_stream(new_hand, SUFFIX))
        answers: list[SchemaAnswer] = []
        wait_for(lambda: answers.extend(sc.poll()) or answers, 5, "the replayed schema")
        assert answers[0].msg_type is not None, answers[0].why
        assert answers[0].msg_type.NAME == "slip_estimate"
        assert done.wait(30), "the replay did not end"
        assert keys.user_stream(new_hand, SUFFIX) in res[0].keys
