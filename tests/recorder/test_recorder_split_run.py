"""A lockstep press recorded as a split set by the real stack (``qddhand run --split-size
--split-duration``): the unsplit digest, the senders' counts, each split alone, the tools."""

from __future__ import annotations

import pytest
from helpers import recorded_run, run_cli

from qddhand.recorder import format as fmt
from qddhand.recorder.foxglove_export import scene_of
from qddhand.recorder.reader import open_recording
from qddhand.recorder.split_set import open_recordings
from qddhand.recorder.splits import set_dir, split_path
from qddhand.recorder.tools import digest, missing, sent_per_channel

#: `qddhand digest` of the unsplit `qddhand run press --hand-id h0` (docs/design.md §6)
PRESS_DIGEST = "f52ff7612124"


@pytest.fixture(scope="module")
def press(tmp_path_factory):
    """The split set's directory and its files in index order: 1 s of control time or
    0.1 MB a split, so at least 3 splits of the 2.5 s press."""
    d = set_dir(
        recorded_run(
            "press",
            tmp_path_factory.mktemp("split-run"),
            "--hand-id",
            "h0",
            "--split-size",
            "0.1",
            "--split-duration",
            "1",
        )
    )
    n = len(list(d.glob("*.mcap")))
    return d, [split_path(d, i) for i in range(n)]


def test_the_set_has_the_unsplit_digest_and_every_message_its_senders_counted(press):
    d, files = press
    assert len(files) >= 3 and all(f.is_file() for f in files)
    assert digest(d)[:12] == digest(files[::-1])[:12] == PRESS_DIGEST
    rec = open_recordings(d)
    assert rec.outcome["passed"] and missing(rec) == []
    sent = sent_per_channel(rec)
    summed: dict[str, int] = {}
    for f in files:  # each split's own messages, its head's repeats aside
        part = open_recording(f)
        repeated = [k for k, *_ in part.metadata[fmt.SPLIT]["repeated"]]
        for k, n in part.counts.items():
            summed[k] = summed.get(k, 0) + n - repeated.count(k)
    assert {k: summed.get(k, 0) for k in sent} == sent and summed == rec.counts


def test_each_split_opens_alone_with_every_channel_so_far_and_the_session(press):
    d, files = press
    seen: set[str] = set()
    for i, f in enumerate(files):
        part = open_recording(f)
        assert part.metadata[fmt.SPLIT]["index"] == i
        assert part.session["scenario"] == "press" and part.session["config"]["graph"]
        assert part.n_fingers == 2 and "press.toml" in part.attachments
        assert seen <= set(part.channels)
        seen |= set(part.channels)
        if i:  # every service's last health, repeated at its head
            assert {k for k, *_ in part.metadata[fmt.SPLIT]["repeated"]} >= {
                "hand/h0/health/physics",
                "hand/h0/health/coordinator",
            }
    assert set(open_recordings(d).channels) == seen


def test_info_export_digest_and_view_take_the_directory_or_the_files(press, tmp_path, capsys):
    d, files = press
    for given in ([d], files):
        assert run_cli(["info", *given]) == 0
        out = capsys.readouterr().out
        assert f"splits     {len(files)} files" in out
        assert "PASSED" in out and "every message its sender counted" in out
    assert run_cli(["digest", d]) == 0
    assert capsys.readouterr().out.startswith(PRESS_DIGEST)
    assert run_cli(["export", *files, "--csv", tmp_path / "csv", "--keys", "*/verdict"]) == 0
    assert len((tmp_path / "csv" / "verdict.csv").read_text().splitlines()) == 2
    assert run_cli(["export", d, "--foxglove", "-o", tmp_path / "fox.mcap"]) == 0
    assert "outcome" in capsys.readouterr().out  # the verdict of the last split
    notes: list[str] = []
    params, scenario = scene_of(open_recordings(d), notes)  # what `qddhand view --from` draws
    assert params.n_fingers == 2 and scenario.name == "press" and notes == []
