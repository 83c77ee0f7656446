"""``qddhand export REC --foxglove -o OUT.mcap``: a recording as an MCAP file that Foxglove
decodes, every channel JSON with its JSON Schema (docs/design.md §6).

Every selected message goes through :class:`~qddhand.recorder.foxglove_log.FoxgloveLog` at its
recorded log time (control time in lockstep, wall-clock epoch ns in realtime), so the
export's timeline is the recording's; the 3D scene comes from the session's hand parameters
and scenario (rebuilt as resim does) and the selected ground truth and coordinator state.
Every metadata record of the source (session, hand_params, outcome, ...) is copied
verbatim, plus an ``exported`` record; so are the attachments (the scenario TOML). The file
is written as OUT.partial and renamed at the end: a failed export leaves no OUT.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path
from typing import TextIO

import foxglove
from foxglove.mcap import MCAPWriter
from mcap.reader import make_reader

from qddhand.hand_model.params import HandParams
from qddhand.proto import keys
from qddhand.recorder import format as fmt
from qddhand.recorder import progress as prog
from qddhand.recorder.chunks import open_sized
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.export_target import export_input, partial_file
from qddhand.recorder.foxglove_log import FoxgloveLog
from qddhand.recorder.reader import Recording
from qddhand.recorder.resim import hand_params_of, scenario_of, session_overrides
from qddhand.recorder.selection import Selection, span_ns
from qddhand.recorder.split_set import RecordingPath, RecordingSet
from qddhand.scenarios.errors import ScenarioError
from qddhand.scenarios.loader import Scenario

#: Metadata record the export adds: source file and selection.
EXPORTED = "exported"


@dataclasses.dataclass
class FoxgloveExport:
    """What :func:`export_foxglove` wrote."""

    source: Path
    out: Path
    messages: int = 0
    topics: list[str] = dataclasses.field(default_factory=list)  # every channel written
    scene_updates: int = 0
    metadata: list[str] = dataclasses.field(default_factory=list)
    attachments: list[str] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)

    def summary(self) -> str:
        size_kib = self.out.stat().st_size / 1024
        scene = [t for t in self.topics if not t.startswith(keys.ROOT + "/")]
        lines = [
            f"wrote {self.out} ({size_kib:.0f} kB): {self.messages} messages on "
            f"{len(self.topics) - len(scene)} data channels, {self.scene_updates} scene "
            f"updates on {', '.join(scene) or 'no scene topic (no ground truth selected)'}",
            f"metadata {', '.join(self.metadata)}; "
            f"attachments {', '.join(self.attachments) or '-'}",
        ]
        return "\n".join(lines + [f"note: {n}" for n in self.notes])


def _hand_id(rec: Recording, topics: list[str]) -> str:
    hid = rec.session.get("hand_id")
    return str(hid) if hid else keys.split(topics[0])[0]


def _copy_records(rec: Recording, writer: MCAPWriter, res: FoxgloveExport) -> None:
    """Every metadata record and attachment of ``rec``, verbatim; of a split set, its
    session's records (recorder.split_set) and its first split's attachments."""
    with open_sized(rec.files[0]) as f:
        reader = make_reader(f)
        records = [(r.name, r.metadata) for r in reader.iter_metadata()]
        if isinstance(rec, RecordingSet):
            records = [(n, fmt.encode_metadata(d)) for n, d in rec.metadata.items()]
        for name, data in records:
            writer.write_metadata(name, data)
            res.metadata.append(name)
        for a in reader.iter_attachments():
            writer.attach(
                log_time=a.log_time,
                create_time=a.create_time,
                name=a.name,
                media_type=a.media_type,
                data=a.data,
            )
            res.attachments.append(a.name)


def scene_of(rec: Recording, notes: list[str]) -> tuple[HandParams, Scenario | None]:
    """The hand parameters and scenario a recording's scene is drawn from (as resim rebuilds
    them); scenario None, noted, when it does not load: the hand without objects."""
    params = hand_params_of(rec, notes)
    try:
        scenario, _ = scenario_of(rec, session_overrides(rec.session), notes)
    except RecordingError as e:
        notes.append(f"the scene has no objects: {e}")
        return params, None
    return params, scenario


def export_foxglove(
    path: RecordingPath,
    out: str | os.PathLike[str],
    selection: Selection | None = None,
    *,
    progress: bool | None = None,
    stream: TextIO | None = None,
    scene_period_ns: int = 33_333_333,
) -> FoxgloveExport:
    """Write the Foxglove export of ``path`` (see the module docstring) to ``out``.

    ``selection``: the keys and time window (default: all of it). ``progress``: a progress
    line on ``stream`` (default stderr); None = only if it is a terminal. Bad input raises
    RecordingError before ``out`` is touched."""
    selection = selection or Selection()
    src = export_input(path, out, selection)
    rec, dst, topics, start_ns, end_ns = src.rec, src.dst, src.topics, src.start_ns, src.end_ns
    res = FoxgloveExport(rec.path, dst)
    params, scenario = scene_of(rec, res.notes)
    ctx = foxglove.Context()
    try:
        flog = FoxgloveLog(
            ctx, params, scenario, _hand_id(rec, topics), scene_period_ns=scene_period_ns
        )
    except ScenarioError as e:
        raise RecordingError(f"scenario of {rec.path}: {e}") from None

    stream = sys.stderr if stream is None else stream
    bar = prog.Progress(stream if prog.wanted(progress, stream) else None, "export")
    first_ns, length_ns = span_ns(rec, start_ns, end_ns)
    try:
        with (
            partial_file(dst) as partial,
            foxglove.open_mcap(partial, allow_overwrite=True, context=ctx) as writer,
        ):
            _copy_records(rec, writer, res)
            writer.write_metadata(
                EXPORTED,
                fmt.encode_metadata(
                    {
                        "source": str(rec.path),
                        "keys": list(selection.keys),
                        "exclude": list(selection.exclude),
                        "start_s": selection.start_s,
                        "end_s": selection.end_s,
                    }
                ),
            )
            res.metadata.append(EXPORTED)
            for key, log_ns, msg in rec.decoded(topics, start_ns=start_ns, end_ns=end_ns):
                flog.log(key, msg, log_ns)
                res.messages += 1
                bar.update((log_ns - first_ns) / length_ns, f"{res.messages} msgs")
            bar.update(1.0, f"{res.messages} msgs", force=True)
    finally:
        bar.end()
    res.topics = sorted(flog.channels)
    res.scene_updates = flog.scene_updates
    return res
