"""Split recordings (recorder.splits, recorder.split_set): a synthetic session written whole
and split, read back as one session; the set's errors; the split policy itself."""

from __future__ import annotations

import random
import shutil
import time

import pytest
from helpers import client, run_cli, standalone_router, wait_for
from mcap.reader import make_reader

from qddhand.cli import main
from qddhand.proto import keys
from qddhand.proto.fields import Float
from qddhand.proto.message import T_NS, TICK, field, message
from qddhand.recorder import format as fmt
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.replay import replay
from qddhand.recorder.split_set import merge_in_time, open_recordings
from qddhand.recorder.splits import SplitPolicy, merge_stats, split_path
from qddhand.recorder.tools import digest, export_csv, info
from qddhand.recorder.writer import SessionWriter
from qddhand.services.shell.schemas import parse_reply, schema_reply

TICKS = 300
MSGS = [(k, msg.encode()) for k, msg in synthetic.messages("h0", TICKS)]  # health's wall_ns once
META = {
    "session": {"scenario": "press", "seed": 0, "clock": "lockstep", "hand_id": "h0"},
    "hand_params": {"n1": 2.57},
}


def write(path, split: SplitPolicy | None = None, flush_every: int = 0) -> SessionWriter:
    """The synthetic session into ``path`` (split by ``split``; the same receive times every
    time), flushed every ``flush_every`` messages as the recorder flushes (0: never)."""
    w = SessionWriter(path, META, [("press.toml", b'name = "press"\n')], split=split)
    for i, (key, payload) in enumerate(MSGS, 1):
        w.record(key, payload, 10**18 + i, None)
        if flush_every and i % flush_every == 0:
            w.flush()
    w.finish({"passed": True})
    return w


def files_of(directory) -> list:
    """A split set's files in index order."""
    return sorted(directory.iterdir(), key=lambda f: int(f.stem.rsplit("_", 1)[1]))


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """(the unsplit file, the split set's directory) of one synthetic session: 50 ms splits."""
    d = tmp_path_factory.mktemp("splits")
    whole = write(d / "whole.mcap").path
    split = write(d / "rec.mcap", SplitPolicy(duration_ns=50_000_000)).path
    return whole, split


def test_a_split_set_reads_as_the_unsplit_session(pair):
    whole, split = pair
    files = files_of(split)
    assert split.name == "rec" and [f.name for f in files] == [
        f"rec_{i}.mcap" for i in range(len(files))
    ]
    assert len(files) >= 6  # 0.3 s of control time in 50 ms windows
    a, b = open_recording(whole), open_recordings(split)
    assert b.counts == a.counts and b.message_count == a.message_count
    assert (b.start_ns, b.end_ns, b.outcome) == (a.start_ns, a.end_ns, a.outcome)
    stats = lambda r: {k: v["count"] for k, v in r.metadata[fmt.RECEIVE_STATS].items()}  # noqa: E731
    assert stats(b) == stats(a)
    assert list(b.messages()) == list(a.messages())
    assert digest(split) == digest(whole) == digest(random.sample(files, len(files)))


def test_each_split_is_a_complete_recording_with_the_latched_streams_at_its_head(pair):
    _, split = pair
    seen: set[str] = set()
    session_ids = set()
    files = files_of(split)
    for i, f in enumerate(files):
        part = open_recording(f)
        assert part.session["scenario"] == "press" and part.hand_params == META["hand_params"]
        assert set(part.attachments) == {"press.toml"}
        assert seen <= set(part.channels)  # every channel registered before it
        seen |= set(part.channels)
        rec = part.metadata[fmt.SPLIT]
        assert rec["index"] == i
        session_ids.add(rec["session_id"])
        with open(f, "rb") as fh:  # the repeats: sequence 0, listed in the split record
            zero = [
                [ch.topic, msg.log_time, msg.publish_time]
                for _, ch, msg in make_reader(fh).iter_messages()
                if msg.sequence == 0
            ]
        assert zero == rec["repeated"]
        assert all(k.startswith("hand/h0/health/") for k, *_ in zero)
        assert (i > 0) == bool(zero)  # the physics health of the splits before
        assert (fmt.OUTCOME in part.metadata) == (f == files[-1])
    assert len(session_ids) == 1


def test_info_export_and_replay_take_the_set(pair, tmp_path, capsys):
    whole, split = pair
    text = info(split)
    assert "splits     " in text and "every message its sender counted" in text
    assert "split      2 of a split recording" in info(split_path(split, 2))
    export_csv(whole, tmp_path / "a")
    export_csv(files_of(split)[::-1], tmp_path / "b")
    for f in sorted((tmp_path / "a").iterdir()):
        assert (tmp_path / "b" / f.name).read_bytes() == f.read_bytes(), f.name
    assert run_cli(["digest", split]) == 0
    assert capsys.readouterr().out.startswith(digest(whole))
    with standalone_router(tmp_path / "router.log") as port:
        got: list[tuple[str, bytes]] = []
        s = client(port)
        try:
            s.declare_subscriber(
                keys.everything("rp"), lambda x: got.append((str(x.key_expr), x.payload.to_bytes()))
            )
            time.sleep(0.3)  # the router learns the subscription
            res = replay(split, rate=None, hand_id="rp", connect=f"tcp/127.0.0.1:{port}")
            want = [(keys.rehome(k, "rp"), d) for k, _, _, d in open_recording(whole).messages()]
            wait_for(lambda: len(got) >= len(want), 10, "the replayed messages")
        finally:
            s.close()
    assert res.messages == len(want) and got == want


@message("probe", version=1)
class Probe:
    """A user's message type."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    x_m: float = field(Float())


def test_a_user_streams_channel_and_schema_are_in_every_split_after_it(tmp_path):
    key = keys.user_stream("h0", "probe/x")
    cls = parse_reply(schema_reply(Probe, "probe/x"), "probe/x")
    w = SessionWriter(tmp_path / "u.mcap", META, split=SplitPolicy(duration_ns=10_000_000))
    w.register(key, cls)
    for k in range(40):
        assert w.record(key, Probe(k, k * 1_000_000, 0.1 * k).encode(), 10**18 + k, None) == ""
    w.finish({})
    files = files_of(w.path)
    assert len(files) == 4
    assert all(open_recording(f).channels[key].user for f in files)
    rec = open_recordings(w.path)
    assert rec.user_channels == [key] and rec.counts == {key: 40}
    assert [msg.x_m for _, _, msg in rec.decoded()] == [0.1 * k for k in range(40)]


def test_a_size_limit_splits_at_chunks(tmp_path):
    limit = 20_000
    whole = write(tmp_path / "w.mcap", flush_every=40).path
    split = write(tmp_path / "s.mcap", SplitPolicy(size_bytes=limit), flush_every=40).path
    files = files_of(split)
    assert len(files) >= 3
    assert all(f.stat().st_size >= limit for f in files[:-1])
    assert digest(split) == digest(whole)
    assert open_recordings(split).counts == open_recording(whole).counts


def test_a_broken_set_is_one_error_naming_what_is_wrong(pair, tmp_path):
    whole, split = pair
    holed = shutil.copytree(split, tmp_path / "rec")
    split_path(holed, 2).unlink()
    with pytest.raises(RecordingError, match=r"split 2 of the set is missing: .*rec_2\.mcap"):
        open_recordings(holed)
    with pytest.raises(RecordingError, match="split 0 of the set is missing"):
        open_recordings([split_path(split, 1), split_path(split, 3)])
    other = write(tmp_path / "other.mcap", SplitPolicy(duration_ns=100_000_000)).path
    with pytest.raises(RecordingError, match="a split of another session"):
        open_recordings([split_path(split, 0), split_path(other, 1)])
    with pytest.raises(RecordingError, match="both split 1"):
        open_recordings([split_path(split, 0), split_path(split, 1), split_path(holed, 1)])
    with pytest.raises(RecordingError, match="is not a split"):
        open_recordings([split_path(split, 0), whole])
    with pytest.raises(RecordingError, match="is a directory without a split recording"):
        open_recordings(tmp_path)
    with pytest.raises(RecordingError, match="holds recordings already"):
        write(tmp_path / "rec.mcap", SplitPolicy(duration_ns=1))


def test_the_policy_splits_by_duration_windows_and_size():
    p = SplitPolicy(duration_ns=10, window_ns=0)
    assert [p.due(0, t, 1) for t in (0, 9, 10, 19, 35, 36, 40)] == [
        False,
        False,
        True,
        False,
        True,
        False,
        True,
    ]
    assert p.window_ns == 40  # windows from the session's start, empty ones skipped
    assert not SplitPolicy(duration_ns=10, window_ns=0).due(0, 10, 0)  # nothing in it yet
    s = SplitPolicy(size_bytes=100)
    assert [s.due(b, 0, 1) for b in (99, 100)] == [False, True] and not s.due(500, 0, 0)


def test_merged_stats_sum_counts_and_keep_the_extremes():
    a = {
        "k": {
            "count": 2,
            "rejected": 1,
            "first_log_ns": 5,
            "last_log_ns": 9,
            "max_latency_ns": None,
        }
    }
    b = {
        "k": {"count": 3, "rejected": 0, "first_log_ns": 10, "last_log_ns": 20, "max_latency_ns": 4}
    }
    assert merge_stats(a, b)["k"] == {
        "count": 5,
        "rejected": 1,
        "first_log_ns": 5,
        "last_log_ns": 20,
        "max_latency_ns": 4,
    }
    assert merge_stats({}, b) == b


def test_merge_in_time_orders_across_sources_and_opens_them_lazily():
    opened: list[int] = []

    def source(i, times):
        opened.append(i)
        yield from ((f"k{i}", t, 0, b"") for t in times)

    sources = [(0, source(0, [0, 5, 12])), (4, source(1, [4, 5, 30])), (100, source(2, [100]))]
    # generators run on first next(): source 2 only once the others are past 100
    out = merge_in_time(sources)
    assert [t for _, t, _, _ in (next(out), next(out), next(out))] == [0, 4, 5]
    assert opened == [0, 1]
    assert [(k, t) for k, t, _, _ in out] == [("k1", 5), ("k0", 12), ("k1", 30), ("k2", 100)]


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["--split-size", "0"], "--split-size must be > 0"),
        (["--split-duration", "-1"], "--split-duration must be > 0"),
        (["--split-size", "1", "--no-record"], "needs one (drop --no-record)"),
    ],
)
def test_run_refuses_a_bad_split_option_before_starting(argv, why, capsys):
    assert main(["run", "press", *argv]) == 2
    assert why in capsys.readouterr().err


def test_run_refuses_a_split_directory_holding_recordings_before_starting(tmp_path, capsys):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "old.mcap").write_bytes(b"")
    argv = ["run", "press", "--split-duration", "1", "--record-path", str(tmp_path / "r.mcap")]
    assert main([*argv, "--log-dir", str(tmp_path / "logs")]) == 2
    assert "holds recordings already" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()
