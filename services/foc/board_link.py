"""The bridge's view of one board over its serial line (pure: bytes and time in, bytes to
send, samples and link changes out; docs/serial_protocol.md §3-4).

``configuring``: the configuration batch is out (resent every :data:`RESEND_S`) and its
replies are awaited; other output (a previous configuration's stream, a boot banner) is
not the configured stream and is skipped. ``running``: every token must be a monitor line
(ASCII) or a telemetry frame (binary), else it is refused and counted. A boot banner
(``MOT:Init``) while running is a board reset; no sample for ``silent_s`` after the first
is a silent board: both send the link back to ``configuring``.
"""

from __future__ import annotations

import dataclasses

from qddhand.services.foc import commander, frames
from qddhand.services.foc.commander import BoardSample, ConfigStep, Pairing, Refused, Tokens

CONFIGURING, RUNNING = "configuring", "running"
RESEND_S = 0.25
_CARRY = 8  # bytes kept between reads so that a boot marker split across two is seen


@dataclasses.dataclass
class LinkStep:
    """What one :meth:`BoardLink.step` produced."""

    out: bytes = b""
    samples: list[BoardSample] = dataclasses.field(default_factory=list)
    changes: list[tuple[str, str]] = dataclasses.field(default_factory=list)  # (kind, why)
    refusals: list[str] = dataclasses.field(default_factory=list)


class BoardLink:
    """One board's protocol state; every method takes time (s) as an argument."""

    def __init__(self, steps: list[ConfigStep], binary: bool, silent_s: float) -> None:
        self.steps, self.binary, self.silent_s = steps, binary, silent_s
        self.batch = commander.batch(steps)
        self.tokens = Tokens()
        self.pairing = Pairing()
        self.state = CONFIGURING
        self.pending: set[str] = set()
        self.sent_s = 0.0
        self.last_sample_s: float | None = None
        self.heard = False  # any byte since the batch went out
        self.seq: int | None = None
        self.frames_lost = 0
        self.board_errors = 0
        self._carry = b""

    def configure(self, now_s: float) -> bytes:
        """Start (or restart) the configuration; the bytes to send."""
        self.state = CONFIGURING
        self.pending = {s.reply for s in self.steps if s.reply}
        self.sent_s, self.heard = now_s, False
        self.last_sample_s, self.seq = None, None
        self.pairing = Pairing()
        return self.batch

    @property
    def missing(self) -> list[str]:
        """The configuration replies not received yet, in batch order."""
        return [s.command for s in self.steps if s.reply in self.pending]

    def step(self, data: bytes, now_s: float) -> LinkStep:
        """Bytes read since the last step; what they and the time passed give."""
        res = LinkStep()
        self.heard = self.heard or bool(data)
        window = self._carry + data
        self._carry = window[-_CARRY:]
        if commander.BOOT.search(window) and self.state == RUNNING:
            res.changes.append(("reset", "boot banner: the board reset"))
            res.out += self.configure(now_s)
        self.tokens.feed(data)
        while True:
            binary = self.state == RUNNING and self.binary
            try:
                token = self.tokens.next(b"\0" if binary else b"\n\0")
            except Refused as e:
                res.refusals.append(str(e))
                continue
            if token is None:
                break
            self._token(token, now_s, binary, res)
        if self.state == CONFIGURING and now_s - self.sent_s >= RESEND_S:
            res.out += self.configure(now_s)
        silent = self.last_sample_s is not None and now_s - self.last_sample_s > self.silent_s
        if self.state == RUNNING and silent:
            res.changes.append(("silent", f"no reading for {self.silent_s * 1e3:.0f} ms"))
            res.out += self.configure(now_s)
        return res

    def _token(self, token: bytes, now_s: float, binary: bool, res: LinkStep) -> None:
        if self.state == CONFIGURING:
            text = token.decode("ascii", "replace")
            if text == "err":
                self.board_errors += 1
            self.pending.discard(text)
            if not self.pending:
                self.state = RUNNING
                res.changes.append(("configured", "board configured"))
            return
        try:
            if binary:
                seq, sample = frames.decode(token)
                if self.seq is not None:
                    self.frames_lost += (seq - self.seq - 1) & 0xFF
                self.seq = seq
            else:
                sample = self.pairing.add(*commander.parse_monitor(token))
        except Refused as e:
            res.refusals.append(str(e))
            return
        if sample is not None:
            self.last_sample_s = now_s
            res.samples.append(sample)
