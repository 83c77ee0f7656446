import time

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import synthetic
from qddhand.recorder.tools import canonical_payload, digest
from qddhand.recorder.writer import SessionWriter


def _write(path, msgs):
    with SessionWriter(path, {"session": {}}) as w:
        for key, msg in msgs:
            w.record(key, msg.encode(), time.time_ns(), None)
    return path


def test_identical_sessions_same_digest(tmp_path):
    a = synthetic.write_session(tmp_path / "a.mcap", ticks=60).path
    time.sleep(0.01)  # other wall times, start time, health wall_ns
    b = synthetic.write_session(tmp_path / "b.mcap", ticks=60).path
    assert a.read_bytes() != b.read_bytes()
    assert digest(a) == digest(b)
    assert digest(a) != digest(synthetic.write_session(tmp_path / "c.mcap", 60, seed=1).path)


def test_changed_payload_changes_digest(tmp_path):
    msgs = list(synthetic.messages(ticks=20))
    base = digest(_write(tmp_path / "a.mcap", msgs))
    i = next(j for j, (_, x) in enumerate(msgs) if isinstance(x, m.RotorState) and x.tick == 5)
    key, msg = msgs[i]
    moved = m.RotorState(msg.tick, msg.t_ns, ((9.0, 9.0), (0.0, 0.0)), msg.velocity_rad_s)
    changed = [*msgs[:i], (key, moved)]
    changed += msgs[i + 1 :]
    assert digest(_write(tmp_path / "b.mcap", changed)) != base


def test_health_and_wall_fields_do_not_count(tmp_path):
    msgs = list(synthetic.messages(ticks=20))
    no_health = [(k, x) for k, x in msgs if not isinstance(x, m.Health)]
    extra = m.Health(
        3, 3, "foc0", "running", 9.0, 1, 1, 1, 5, 0, 0, 7, 8, 9, 0, {"x": 1}, 123, 1.0, 5.0
    )
    more = [*msgs, (keys.health("h0", "foc0"), extra)]
    d = digest(_write(tmp_path / "a.mcap", msgs))
    assert digest(_write(tmp_path / "b.mcap", no_health)) == d
    assert digest(_write(tmp_path / "c.mcap", more)) == d


def test_canonical_payload_drops_wall_fields_at_any_depth():
    import msgpack

    a = msgpack.packb({"t_ns": 1, "wall_ns": 5, "x": {"wall_t": 1, "b": 2, "a": 1}})
    b = msgpack.packb({"x": {"a": 1, "b": 2}, "t_ns": 1, "wall_ns": 9})
    assert canonical_payload(a) == canonical_payload(b)
