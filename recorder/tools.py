"""Inspection tools behind the CLI subcommands: info, digest, export, recover.

Each takes a path (a recording, or a split set: a directory or a list of its files,
recorder.split_set), returns data or text and raises :class:`RecordingError` on bad input.
"""

from __future__ import annotations

import csv
import hashlib
import os
import struct
import time
from pathlib import Path
from typing import Any

import msgpack

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder import format as fmt
from qddhand.recorder.chunks import check_chunks
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import Recording
from qddhand.recorder.salvage import recover
from qddhand.recorder.selection import Selection
from qddhand.recorder.split_set import RecordingPath, open_recordings
from qddhand.services.errors import ConfigError
from qddhand.services.shell import deadlines
from qddhand.services.shell.graph import Graph

__all__ = ["canonical_payload", "digest", "export_csv", "flatten", "info", "recover", "verify"]


def info(path: RecordingPath) -> str:
    """Human-readable summary: duration, session, outcome and channels with counts and rates."""
    rec = open_recordings(path)
    s = rec.session
    spans = {k: _span(rec, k) for k in rec.channels}
    run = spans.get(keys.truth(s.get("hand_id", ""))) if "hand_id" in s else None
    if run is None:
        run_s, what = rec.duration_ns / 1e9, "the whole recording"
    else:
        run_s, what = run[0], f"ground truth {run[1]:.3f} .. {run[2]:.3f} s"
    size_mib = sum(p.stat().st_size for p in rec.files) / 2**20
    since = "control time" if rec.lockstep else f"since {_utc(rec.origin_ns)}"
    split = rec.metadata.get(fmt.SPLIT)
    lines = [
        f"recording  {rec.path} ({size_mib:.2f} MiB)",
        *split_lines(rec.files, split),
        f"duration   {run_s:.3f} s ({what}); the file spans {rec.session_s(rec.start_ns):.3f} "
        f".. {rec.session_s(rec.end_ns):.3f} s session time ({since}), "
        f"{rec.message_count} messages, {rec.chunk_count} chunks",
        "session    "
        + " ".join(
            f"{k}={s.get(k)}"
            for k in ("scenario", "seed", "clock", "hand_id", "start_wall_utc", "git_revision")
        ),
        f"hand       {rec.n_fingers} fingers",
        "versions   " + " ".join(f"{k}={v}" for k, v in (s.get("versions") or {}).items()),
        "outcome    " + _outcome_line(rec.outcome),
    ]
    if stop := stopped_text(rec):
        lines.append(f"stopped    {stop}")
    if "recovered" in rec.metadata:
        r = rec.metadata["recovered"]
        lines.append(f"recovered  from {r.get('source')} ({r.get('chunks')} chunks salvaged)")
    lines.append("channels")
    width = max((len(k) for k in rec.channels), default=10)
    for key, ch in rec.channels.items():
        dur_s = spans[key][0] if spans[key] else rec.duration_ns / 1e9
        rate = f"{ch.count / dur_s:10.1f} Hz" if dur_s > 0 else "         - Hz"
        user = "  user" if ch.user else ""
        lines.append(f"  {key:<{width}}  {ch.schema_name:<20} {ch.count:>9}  {rate}{user}")
    lines += [f"  {why}" for why in rec.skipped]
    if rec.attachments:
        lines.append("attachments " + ", ".join(sorted(rec.attachments)))
    if not rec.lockstep and "hand_id" in s:  # lockstep loops have no deadlines
        outcomes = deadlines.tally(_health(rec), deadlines.loops_of(recorded_graph(rec)))
        if outcomes:
            lines.append("deadlines")
            lines += [f"  {line}" for line in deadlines.describe(outcomes)]
    if "hand_id" in s:
        lines += [f"lost       {gap}" for gap in lost(rec)]
    if split:
        lines.append("streams    one split of a session: open the whole set to check its counts")
    elif rec.lockstep and "hand_id" in s:
        gaps = missing_text(rec)
        lines.append(
            f"streams    short of their senders' counts: {gaps} (a gap in the recording, or a "
            "replay of part of a session)"
            if gaps
            else "streams    every message its sender counted"
        )
    return "\n".join(lines)


def split_lines(files: list[Path], split: dict[str, Any] | None) -> list[str]:
    """What ``info`` says of a split set (its ``files``) or of one split alone (its ``split``
    record); nothing for an unsplit recording."""
    if len(files) > 1:
        return [f"splits     {len(files)} files: {files[0].name} .. {files[-1].name}"]
    if not split:
        return []
    n = len(split.get("repeated") or [])
    return [
        f"split      {split.get('index')} of a split recording (session "
        f"{str(split.get('session_id'))[:12]}); its head repeats {n} latched messages"
    ]


def recorded_graph(rec: Recording) -> Graph | None:
    """The graph the session ran in (its services' ``graph`` setting, in the session
    record); None when it ran in compose.yaml's own (``QDD_GRAPH`` unset)."""
    config = rec.session.get("config")
    text = config.get("graph", "") if isinstance(config, dict) else ""
    if not text:
        return None
    try:
        return Graph.from_json(text)
    except ConfigError:
        return None


def _health(rec: Recording) -> list[m.Health]:
    prefix = f"{keys.hand(rec.session['hand_id'])}/health/"
    health = [k for k in rec.channels if k.startswith(prefix)]
    return [h for _, _, h in rec.decoded(health)] if health else []


def sent_per_channel(rec: Recording) -> dict[str, int]:
    """Messages per recorded channel that the senders counted in their last health message
    in the file (``encoder/between`` on ``encoder``: keys.recorded); a service's own counters
    that are no stream (e.g. ``recorded``) left out."""
    hand = keys.hand(rec.session["hand_id"])
    sent: dict[str, int] = {}
    for counts in {h.service: h.sent for h in _health(rec)}.values():
        for suffix, n in counts.items():
            key = f"{hand}/{suffix}"
            try:
                keys.message_type(key)
            except ProtoError:
                continue
            channel = keys.recorded(key)
            sent[channel] = sent.get(channel, 0) + n
    return sent


def missing(rec: Recording) -> list[tuple[str, int, int]]:
    """(channel, sent, recorded) of each stream whose senders counted more messages than the
    file holds: a gap (docs/design.md §9, a put blocked for 5 s). Lockstep only: there every
    loop waits for the recorder before its first message, so nothing sent is before it."""
    have = rec.counts
    sent = sent_per_channel(rec)
    return [(k, n, have.get(k, 0)) for k, n in sorted(sent.items()) if have.get(k, 0) < n]


def lost(rec: Recording) -> list[str]:
    """The details of the recorder's ``gap`` events (recorder.losses): each stream, count
    and time range in which messages its senders counted never reached the file."""
    hand = keys.hand(rec.session["hand_id"])
    events = [k for k in rec.channels if k.startswith(f"{hand}/event/")]
    if not events:
        return []
    return [e.detail for _, _, e in rec.decoded(events) if e.kind == m.EventKind.GAP]


def stopped_text(rec: Recording) -> str:
    """Why and where the recorder finished the file early (a full disk: its ``stopped``
    record, recorder.sink), in words; '' for a file finished at the session's end."""
    st = rec.metadata.get(fmt.STOPPED)
    if not st:
        return ""
    end = st.get("end_log_ns")
    at = f"{rec.session_s(end):.3f} s" if isinstance(end, int) else "its start"
    return (
        f"the recorder stopped writing at {at} (session time): {st.get('reason')}; the file "
        f"is valid up to there ({st.get('messages')} messages), the rest of the session is "
        "not recorded"
    )


def missing_text(rec: Recording) -> str:
    """:func:`missing` in words ('' when nothing is missing)."""
    gaps = missing(rec)
    return "; ".join(f"{k}: {got} of {n} recorded" for k, n, got in gaps)


def verify(path: RecordingPath) -> str:
    """The line of ``info --verify``: every chunk (of every split) read and its CRC checked;
    RecordingError naming the damaged chunks (recorder.chunks) otherwise."""
    rec = open_recordings(path)
    n = sum(check_chunks(f, rec.session_s) for f in rec.files)
    return f"verify     {n} chunks read, every CRC matches"


def _span(rec: Recording, key: str) -> tuple[float, float, float] | None:
    """(duration s, first s, last s) of a stream from the recorder's receive stats: a stream
    of n messages over first .. last covers n periods, (last - first) * n / (n - 1); None
    for fewer than two messages or a file without per-stream log times."""
    st = (rec.metadata.get(fmt.RECEIVE_STATS) or {}).get(key) or {}
    first, last, n = st.get("first_log_ns"), st.get("last_log_ns"), st.get("count", 0)
    if first is None or last is None or n < 2 or last <= first:
        return None
    return (last - first) / 1e9 * n / (n - 1), rec.session_s(first), rec.session_s(last)


def _utc(wall_ns: int) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(wall_ns / 1e9))


def _outcome_line(outcome: dict[str, Any] | None) -> str:
    if not outcome:
        return "none (no verdict recorded)"
    verdict = "PASSED" if outcome.get("passed") else "FAILED"
    metrics = " ".join(f"{k}={v:.6g}" for k, v in sorted((outcome.get("metrics") or {}).items()))
    return f"{verdict} {outcome.get('scenario', '')}: {outcome.get('reason', '')}  {metrics}"


def _strip_wall(v: Any) -> Any:
    """Drop ``wall_*`` fields at any depth and sort map keys (a canonical form)."""
    if isinstance(v, dict):
        return {k: _strip_wall(v[k]) for k in sorted(v) if not str(k).startswith("wall_")}
    if isinstance(v, list):
        return [_strip_wall(x) for x in v]
    return v


def canonical_payload(payload: bytes) -> bytes:
    """The payload without wall-clock fields, re-packed with sorted keys."""
    try:
        return msgpack.packb(_strip_wall(msgpack.unpackb(payload, raw=False)))
    except Exception as e:  # msgpack raises several unrelated types
        raise RecordingError(f"payload is not msgpack: {e}") from None


def digest(path: RecordingPath) -> str:
    """sha256 (hex) of every non-health message in (key, log time, canonical payload) order.

    Two lockstep runs of the same scenario, seed and code give the same digest; wall-clock
    fields and health messages (wall-timed by nature) do not enter it; a split set's is the
    unsplit recording's.
    """
    rec = open_recordings(path)
    wanted = [k for k, ch in rec.channels.items() if ch.msg_type is not m.Health]
    items = sorted(
        (key, log_ns, canonical_payload(data)) for key, log_ns, _, data in rec.messages(wanted)
    )
    h = hashlib.sha256()
    for key, log_ns, data in items:
        k = key.encode()
        h.update(struct.pack("<I", len(k)) + k + struct.pack("<QI", log_ns, len(data)) + data)
    return h.hexdigest()


def flatten(v: Any, prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """Nested maps/lists -> one level with dotted names (``fingertip_m.0.1``)."""
    out = {} if out is None else out
    if isinstance(v, dict):
        for k, x in v.items():
            flatten(x, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(v, (list, tuple)):
        for i, x in enumerate(v):
            flatten(x, f"{prefix}.{i}", out)
    else:
        out[prefix] = v
    return out


def csv_name(key: str) -> str:
    """``hand/h0/finger/0/encoder`` -> ``finger_0_encoder.csv``."""
    return keys.split(key)[1].replace("/", "_") + ".csv"


def export_csv(
    path: RecordingPath,
    out_dir: str | os.PathLike[str],
    selection: Selection | None = None,
) -> list[Path]:
    """One CSV per selected channel in ``out_dir`` (decoded and validated); columns are the
    flattened fields in first-seen order (variable-length fields leave cells empty), then
    ``session_s`` (session time, recorder.selection). Returns the files."""
    rec: Recording = open_recordings(path)
    selection = selection or Selection()
    topics = selection.topics(rec)
    start_ns, end_ns = selection.window_ns(rec)
    rows: dict[str, list[dict[str, Any]]] = {k: [] for k in topics}
    for key, log_ns, msg in rec.decoded(topics, start_ns=start_ns, end_ns=end_ns):
        row = flatten(msg.to_dict())
        row["session_s"] = f"{rec.session_s(log_ns):.9f}"
        rows[key].append(row)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RecordingError(f"cannot create {out}: {e}") from None
    files = []
    for key, recs in rows.items():
        columns = list(dict.fromkeys(c for r in recs for c in r))
        p = out / csv_name(key)
        with open(p, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, restval="")
            w.writeheader()
            w.writerows(recs)
        files.append(p)
    return files
