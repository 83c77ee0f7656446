import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import digest, export_csv, info


def _foreign(path, schema_encoding="protobuf", message_encoding="protobuf"):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foo.Bar", schema_encoding, b"\x00")
        cid = w.register_channel("hand/h0/rotor", message_encoding, sid)
        w.add_message(cid, 1, b"\x01", 1)
        w.add_metadata("session", {"scenario": '"press"'})
        w.finish()
    return path


def test_directory(tmp_path):
    with pytest.raises(RecordingError, match="is a directory"):
        open_recording(tmp_path)


def test_missing(tmp_path):
    with pytest.raises(RecordingError, match="no such recording"):
        info(tmp_path / "nope.mcap")


def test_empty(tmp_path):
    (tmp_path / "e.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match="empty"):
        digest(tmp_path / "e.mcap")


def test_not_mcap(tmp_path):
    (tmp_path / "t.mcap").write_text("just some text\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recording(tmp_path / "t.mcap")


def test_truncated_suggests_recover(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=20)
    data = p.read_bytes()
    for size in (8, 100, len(data) // 2, len(data) - 1):
        p.write_bytes(data[:size])
        with pytest.raises(RecordingError, match=r"truncated.*qddhand recover"):
            open_recording(p)


def test_foreign_schema_encoding(tmp_path):
    p = _foreign(tmp_path / "f.mcap", message_encoding="msgpack")
    with pytest.raises(
        RecordingError, match=r"not a qddhand recording.*schema encoding 'protobuf'"
    ):
        open_recording(p)


def test_foreign_message_encoding(tmp_path):
    p = _foreign(tmp_path / "f.mcap", schema_encoding="jsonschema")
    with pytest.raises(RecordingError, match="message encoding 'protobuf'"):
        export_csv(p, tmp_path / "out")


def test_foreign_schema_version(tmp_path):
    p = tmp_path / "f.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(
            "qddhand.rotor", "jsonschema", b'{"properties": {"v": {"const": 9}}}'
        )
        w.register_channel("hand/h0/rotor", "msgpack", sid)
        w.add_metadata("session", {})
        w.finish()
    with pytest.raises(RecordingError, match="schema version 9"):
        open_recording(p)


def _copy(src, dst, schema_data=lambda name, data: data, more=lambda w: None) -> None:
    """Copy a recording record by record, rewriting schema data, adding ``more(w)``."""
    with open(src, "rb") as f_in, open(dst, "wb") as f:
        r = make_reader(f_in)
        w = Writer(f)
        w.start()
        summary = r.get_summary()
        ids = {
            sid: w.register_schema(sch.name, sch.encoding, schema_data(sch.name, sch.data))
            for sid, sch in summary.schemas.items()
        }
        chans = {
            cid: w.register_channel(ch.topic, ch.message_encoding, ids[ch.schema_id])
            for cid, ch in summary.channels.items()
        }
        for md in r.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        for _, ch, msg in r.iter_messages():
            w.add_message(chans[ch.id], msg.log_time, msg.data, msg.publish_time)
        more(w)
        w.finish()


def test_a_channel_of_an_older_schema_version_is_skipped_and_the_rest_read(tmp_path):
    """A recording made before a message type's version bump (e.g. Health v2) still opens:
    that channel is skipped with a note, the others read as usual."""
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=20)
    d = digest(p)
    old = tmp_path / "old.mcap"

    def health_v2(name: str, data: bytes) -> bytes:
        return data.replace(b'"const": 3', b'"const": 2') if name == "qddhand.health" else data

    _copy(p, old, schema_data=health_v2)
    rec = open_recording(old)
    health = keys.health("h0", "physics")
    assert health not in rec.channels and any(health in why for why in rec.skipped)
    assert all(c.msg_type is not m.Health for c in rec.channels.values())
    assert digest(old) == d  # health never counts
    assert "schema version 2 (this reader: 3), skipped" in info(old)


def test_a_channel_of_a_retired_key_is_skipped_and_the_rest_read(tmp_path):
    """A recording made before encoder v2 has finger/N/applied channels, which no key
    carries now: they are skipped with a note saying where their content went."""
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=20)
    old = tmp_path / "old.mcap"

    def applied_channel(w: Writer) -> None:
        schema = w.register_schema(
            "qddhand.applied", "jsonschema", b'{"properties": {"v": {"const": 1}}}'
        )
        w.add_message(
            w.register_channel("hand/h0/finger/0/applied", "msgpack", schema), 0, b"\x80", 0
        )

    _copy(p, old, more=applied_channel)
    rec = open_recording(old)
    assert "hand/h0/finger/0/applied" not in rec.channels
    assert rec.skipped == [
        "channel 'hand/h0/finger/0/applied': a retired key "
        "(encoder v2 carries the applied torque), skipped"
    ]
    assert digest(old) == digest(p)


def test_a_channel_outside_the_hand_keys_is_refused_in_one_line(tmp_path):
    p = tmp_path / "f.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("qddhand.rotor", "jsonschema", b"{}")
        w.register_channel("/diagnostics", "msgpack", sid)
        w.add_metadata("session", {})
        w.finish()
    with pytest.raises(RecordingError, match="not a hand key"):
        open_recording(p)


def test_mcap_without_session_metadata(tmp_path):
    p = tmp_path / "f.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(RecordingError, match="no 'session' metadata"):
        open_recording(p)
