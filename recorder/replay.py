"""Replay: republish a recording onto Zenoh (docs/design.md §6).

Messages go out in log-time (control-time) order with their recorded relative timing
scaled by ``rate`` (1.0 = physical time; ``rate=None`` = as fast as possible), on the same
keys or rehomed under another hand id (``keys.rehome``). Payloads are the recorded bytes,
unchanged, so a subscriber cannot tell a replay from the live session (``tick`` and
``t_ns`` stay as recorded). Health, verdict and event messages are replayed as recorded:
they are data. Liveliness tokens are not recorded, so none is replayed.

One Zenoh session (client mode, multicast scouting off), closed on every path including
Ctrl-C: a zenoh-python process that exits with a session open hangs (docs/design.md §9).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from importlib import resources
from typing import TextIO

from proto import keys
from proto.errors import ProtoError
from recorder.errors import RecordingError
from recorder.reader import Recording, open_recording

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: Gap between the last message of one pass and the first of the next when looping.
LOOP_GAP_NS = 1_000_000
_PROGRESS_PERIOD_S = 0.2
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


def parse_topics(spec: str | Sequence[str] | None) -> list[str] | None:
    """``"a/*,b/**"`` or a list of globs -> the globs; None = every topic."""
    if spec is None:
        return None
    parts = spec.split(",") if isinstance(spec, str) else [p for s in spec for p in s.split(",")]
    globs = [p.strip() for p in parts if p.strip()]
    if not globs:
        raise RecordingError(f"--topics {spec!r}: give at least one glob, e.g. 'hand/*/finger/**'")
    return globs


def select_topics(rec: Recording, globs: Sequence[str] | None) -> list[str]:
    """The recorded keys matching any of ``globs`` (fnmatch on the key); none is an error."""
    wanted = [k for k in rec.channels if "/alive/" not in k]
    if globs is not None:
        wanted = [k for k in wanted if any(fnmatch.fnmatchcase(k, g) for g in globs)]
        if not wanted:
            known = ", ".join(sorted(rec.channels)) or "(none)"
            raise RecordingError(
                f"--topics {','.join(globs)!r} matches no channel of {rec.path} (channels: {known})"
            )
    if not wanted:
        raise RecordingError(f"{rec.path} has no channel to replay")
    return wanted


def zenoh_config(connect: str, timeout_s: float = 5.0):
    """The client session config of the services (services/zenoh/client.json5)."""
    import zenoh

    text = resources.files("services.zenoh").joinpath("client.json5").read_text()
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


class _Progress:
    """A ``\\r`` status line on a stream: percent of the pass, messages, elapsed."""

    def __init__(self, stream: TextIO | None, total: int) -> None:
        self.stream = stream
        self.total = max(total, 1)
        self.last = 0.0
        self.width = 0

    def update(self, done_in_pass: int, messages: int, passes: int, elapsed: float, force=False):
        if self.stream is None:
            return
        now = time.monotonic()
        if not force and now - self.last < _PROGRESS_PERIOD_S:
            return
        self.last = now
        pct = 100.0 * done_in_pass / self.total
        loop = f"  pass {passes + 1}" if passes else ""
        line = f"replay {pct:5.1f}%  {messages} msgs  {elapsed:6.1f} s{loop}"
        self.width = max(self.width, len(line))
        self.stream.write("\r" + line.ljust(self.width))
        self.stream.flush()

    def end(self) -> None:
        if self.stream is not None and self.width:
            self.stream.write("\n")
            self.stream.flush()


def replay(
    path: str | os.PathLike[str],
    *,
    rate: float | None = 1.0,
    loop: bool = False,
    topics: str | Sequence[str] | None = None,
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
    start again at the end until Ctrl-C (or ``max_passes``). ``progress``: None = only if
    ``stream`` (default stderr) is a terminal. Ctrl-C ends the replay cleanly with
    ``interrupted=True``. Every bad input raises RecordingError before anything is sent.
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
    globs = parse_topics(topics)
    rec = open_recording(path)
    wanted = select_topics(rec, globs)
    out_key = {k: keys.rehome(k, hand_id) if hand_id else k for k in wanted}
    total = sum(rec.channels[k].count for k in wanted)
    stream = sys.stderr if stream is None else stream
    if progress is None:
        progress = bool(getattr(stream, "isatty", lambda: False)())
    bar = _Progress(stream if progress else None, total)
    res = ReplayResult(path=str(rec.path), keys=sorted(set(out_key.values())))

    import zenoh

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
        offset_ns = 0  # wall offset of the current pass, in recorded-time ns
        t0 = time.monotonic()  # pacing starts now, not before the session was open
        while True:
            first_ns: int | None = None
            last_ns = 0
            done = 0
            for key, log_ns, _, data in rec.messages(wanted):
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
                bar.update(done, res.messages, res.passes, time.monotonic() - t0)
            res.passes += 1
            if done == 0 or not loop or (max_passes is not None and res.passes >= max_passes):
                break
            offset_ns += last_ns - (first_ns or 0) + LOOP_GAP_NS
        bar.update(total, res.messages, res.passes - 1, time.monotonic() - t0, force=True)
        res.elapsed_s = time.monotonic() - t0
        time.sleep(linger_s)  # let the transmission queue drain (see LINGER_S)
    except KeyboardInterrupt:
        res.interrupted = True
        res.elapsed_s = time.monotonic() - t0
    finally:
        bar.end()
        session.close()
    return res
