"""Replay: republish a recording onto Zenoh (docs/design.md §6).

Messages go out in log-time (control-time) order with their recorded relative timing
scaled by ``rate`` (1.0 = physical time; ``rate=None`` = as fast as possible), on the same
keys or rehomed under another hand id (``keys.rehome``). Payloads are the recorded bytes,
unchanged, so a subscriber cannot tell a replay from the live session (``tick`` and
``t_ns`` stay as recorded). Health, verdict and event messages are replayed as recorded:
they are data. Liveliness tokens are not recorded, so none is replayed. A user stream's
schema, recorded with its channel, is served on its schema key (``keys.schema``, under the
new hand id too) for the whole replay, as its publisher did (services.shell.schemas).

One Zenoh session (client mode, multicast scouting off), closed on every path including
Ctrl-C: a zenoh-python process that exits with a session open hangs (docs/design.md §9).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from importlib import resources
from typing import TextIO

from qddhand.proto import keys
from qddhand.proto.errors import ProtoError
from qddhand.recorder import progress as prog
from qddhand.recorder.chunks import check_chunks
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.selection import Selection, span_ns
from qddhand.recorder.split_set import RecordingPath, open_recordings

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: Gap between the last message of one pass and the first of the next when looping.
LOOP_GAP_NS = 1_000_000
#: Wait after the last put before closing: ``session.close()`` discards what is still in
#: the transmission queue (measured here: with --max the tail of a replay, sometimes all of
#: it, was lost without this), and zenoh-python has no flush.
LINGER_S = 0.5


@dataclasses.dataclass
class ReplayResult:
    path: str
    messages: int = 0  # published, all passes
    passes: int = 0  # complete passes
    elapsed_s: float = 0.0
    interrupted: bool = False
    keys: list[str] = dataclasses.field(default_factory=list)  # the keys published on

    def summary(self, rate: float | None, hand_id: str | None) -> str:
        speed = "as fast as possible" if rate is None else f"at {rate:g}x"
        under = f" under hand {hand_id}" if hand_id else ""
        how = "interrupted after" if self.interrupted else "replayed"
        mps = self.messages / self.elapsed_s if self.elapsed_s > 0 else 0.0
        return (
            f"{how} {self.messages} messages on {len(self.keys)} keys ({self.passes} complete "
            f"pass{'es' if self.passes != 1 else ''}) of {self.path}{under} {speed} in "
            f"{self.elapsed_s:.2f} s ({mps:.0f} msg/s)"
        )


def zenoh_config(connect: str, timeout_s: float = 5.0):
    """The client session config of the services (services/zenoh/client.json5)."""
    import zenoh

    text = resources.files("qddhand.services.zenoh").joinpath("client.json5").read_text()
    conf = zenoh.Config.from_json5(text)
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("connect/timeout_ms", str(max(1, round(timeout_s * 1000))))
    return conf


def _check_endpoint(connect: str) -> str:
    proto, sep, addr = connect.partition("/")
    if not sep or not proto or not addr:
        raise RecordingError(f"--connect {connect!r}: expected an endpoint like {DEFAULT_CONNECT}")
    return connect


def _detail(res: ReplayResult, elapsed_s: float) -> str:
    loop = f"  pass {res.passes + 1}" if res.passes else ""
    return f"{res.messages} msgs  {elapsed_s:6.1f} s{loop}"


def replay(
    path: RecordingPath,
    *,
    rate: float | None = 1.0,
    loop: bool = False,
    selection: Selection | None = None,
    hand_id: str | None = None,
    connect: str = DEFAULT_CONNECT,
    progress: bool | None = None,
    stream: TextIO | None = None,
    max_passes: int | None = None,
    connect_timeout_s: float = 5.0,
    linger_s: float = LINGER_S,
) -> ReplayResult:
    """Republish ``path`` (see the module docstring); returns what was published.

    ``rate``: time scale (2.0 = twice as fast), None = as fast as possible. ``loop``:
    start again at the end until Ctrl-C (or ``max_passes``). ``selection``: the keys and
    the time window to replay (default: every key, the whole file; a loop repeats the
    window). ``progress``: None = only if ``stream`` (default stderr) is a terminal. Ctrl-C
    ends the replay cleanly with ``interrupted=True``. Every bad input raises
    RecordingError before anything is sent.
    """
    if rate is not None and not (
        isinstance(rate, int | float) and math.isfinite(rate) and rate > 0
    ):
        raise RecordingError(f"--rate must be a finite number > 0 (got {rate!r})")
    if max_passes is not None and max_passes < 1:
        raise RecordingError(f"max_passes must be >= 1 (got {max_passes})")
    if hand_id is not None:
        try:
            keys.check_hand_id(hand_id)
        except ProtoError as e:
            raise RecordingError(f"--hand-id: {e}") from None
    _check_endpoint(connect)
    selection = selection or Selection()
    rec = open_recordings(path)
    wanted = selection.topics(rec)
    start_ns, end_ns = selection.window_ns(rec)
    for f in rec.files:  # a damaged chunk of the window (of any split) before any put
        check_chunks(f, rec.session_s, start_ns, end_ns)
    out_key = {k: keys.rehome(k, hand_id) if hand_id else k for k in wanted}
    span0_ns, span_len_ns = span_ns(rec, start_ns, end_ns)
    stream = sys.stderr if stream is None else stream
    bar = prog.Progress(stream if prog.wanted(progress, stream) else None, "replay")
    res = ReplayResult(path=str(rec.path), keys=sorted(set(out_key.values())))

    import zenoh

    from qddhand.services.shell.schemas import serve_schema

    t0 = time.monotonic()
    try:
        session = zenoh.open(zenoh_config(connect, connect_timeout_s))
    except zenoh.ZError as e:
        detail = str(e).split(" at /", 1)[0]  # drop the Rust source location
        raise RecordingError(
            f"cannot open a Zenoh session to {connect}: {detail} (is a router running there? "
            "start one with `qddhand service router`)"
        ) from None
    try:
        pubs = {
            k: session.declare_publisher(
                out_key[k], congestion_control=zenoh.CongestionControl.BLOCK
            ).put
            for k in wanted
        }
        for k in wanted:  # user streams: their schemas, as their publishers served them
            if rec.channels[k].user:
                serve_schema(session, *keys.split(out_key[k]), rec.channels[k].msg_type)
        offset_ns = 0  # wall offset of the current pass, in recorded-time ns
        t0 = time.monotonic()  # pacing starts now, not before the session was open
        while True:
            first_ns: int | None = None
            last_ns = 0
            done = 0
            for key, log_ns, _, data in rec.messages(wanted, start_ns=start_ns, end_ns=end_ns):
                if first_ns is None:
                    first_ns = log_ns
                last_ns = log_ns
                if rate is not None:
                    due = t0 + (offset_ns + log_ns - first_ns) / rate / 1e9
                    wait = due - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                pubs[key](data)
                done += 1
                res.messages += 1
                frac = (log_ns - span0_ns) / span_len_ns
                bar.update(frac, _detail(res, time.monotonic() - t0))
            res.passes += 1
            if done == 0 or not loop or (max_passes is not None and res.passes >= max_passes):
                break
            offset_ns += last_ns - (first_ns or 0) + LOOP_GAP_NS
        res.passes -= 1  # the line shows the pass it finished
        bar.update(1.0, _detail(res, time.monotonic() - t0), force=True)
        res.passes += 1
        res.elapsed_s = time.monotonic() - t0
        time.sleep(linger_s)  # let the transmission queue drain (see LINGER_S)
    except KeyboardInterrupt:
        res.interrupted = True
        res.elapsed_s = time.monotonic() - t0
    finally:
        bar.end()
        session.close()
    return res
