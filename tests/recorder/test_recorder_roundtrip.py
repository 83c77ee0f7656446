import json
import time

import msgpack
from mcap.reader import make_reader

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import synthetic
from qddhand.recorder.reader import open_recording
from qddhand.recorder.writer import SessionWriter


def test_round_trip_channels_counts_metadata(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=120)
    rec = open_recording(p)
    sent = list(synthetic.messages(ticks=120))
    assert rec.message_count == len(sent)
    assert rec.counts[keys.rotor("h0")] == 120
    assert rec.counts[keys.command("h0", 1)] == 24
    assert rec.channels[keys.truth("h0")].schema_name == "qddhand.truth"
    assert rec.duration_ns == 120 * synthetic.DT_NS
    assert rec.session["scenario"] == "press" and rec.session["seed"] == 0
    assert rec.session["versions"]["mcap"] == "1.6.0"
    assert "start_wall_ns" in rec.session
    assert rec.metadata["hand_params"] == {"n1": 2.57}
    assert rec.outcome["passed"] is True and rec.outcome["metrics"] == {"peak_force_n": 1.5}
    assert rec.attachments == {"press.toml": b'name = "press"\n'}
    stats = rec.metadata["receive_stats"][keys.truth("h0")]
    assert stats["count"] == 120 and stats["rejected"] == 0
    assert stats["first_receive_wall_ns"] <= stats["last_receive_wall_ns"]
    # health carries wall_ns: its publish time and latency come from it
    assert rec.metadata["receive_stats"][keys.health("h0", "physics")]["max_latency_ns"] >= 0
    got = sorted((k, t, d) for k, t, _, d in rec.messages())
    assert [g[:2] for g in got] == sorted((k, msg.t_ns) for k, msg in sent)
    # payloads verbatim (health differs between two generations by its wall_ns only)
    assert [g for g in got if "health" not in g[0]] == sorted(
        (k, msg.t_ns, msg.encode()) for k, msg in sent if "health" not in k
    )
    decoded = [msg for _, _, msg in rec.decoded([keys.verdict("h0")])]
    assert decoded == [sent[-1][1]]


def test_schemas_are_the_message_json_schemas(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=10)
    rec = open_recording(p)
    for key, ch in rec.channels.items():
        assert rec.schemas[ch.schema_name] == ch.msg_type.json_schema(), key


def test_independent_check_with_mcap_reader(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=30)
    n = 0
    with open(p, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == ""
        for schema, channel, msg in reader.iter_messages():
            assert channel.message_encoding == "msgpack"
            assert schema.encoding == "jsonschema"
            cls = keys.message_type(channel.topic)
            assert json.loads(schema.data) == cls.json_schema()
            assert cls.decode(msg.data).t_ns == msg.log_time
            n += 1
        assert reader.get_summary().statistics.chunk_count >= 1
    assert n == len(list(synthetic.messages(ticks=30)))


def test_invalid_payloads_are_skipped_and_counted(tmp_path):
    p = tmp_path / "s.mcap"
    key = keys.rotor("h0")
    good = m.RotorState(1, 1000, ((0.0, 0.0),) * 2, ((0.0, 0.0),) * 2).encode()
    with SessionWriter(p, {"session": {}}) as w:
        now = time.time_ns()
        assert w.record(key, good, now, None) == ""
        assert "msgpack" in w.record(key, b"\xc1", now, None)
        assert "missing field" in w.record(key, msgpack.packb({"t_ns": -1, "v": 2}), now, None)
        bad_len = msgpack.packb({**msgpack.unpackb(good), "angle_rad": [0.0]})  # 1 item
        assert "angle_rad" in w.record(key, bad_len, now, None)  # fully validated
        assert "version" in w.record(key, good.replace(b"\xa1v\x02", b"\xa1v\x07"), now, None)
        assert "contract" in w.record("hand/h0/nothing", good, now, None)
        assert w.record(key, good, now, now - 5) == ""  # sender timestamp -> latency 5 ns
    rec = open_recording(p)
    assert rec.counts == {key: 2}
    st = rec.metadata["receive_stats"]
    assert st[key]["rejected"] == 4 and st[key]["max_latency_ns"] == 5
    assert st["hand/h0/nothing"]["rejected"] == 1
    assert rec.outcome is None
