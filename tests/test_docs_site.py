"""The documentation site builds with `mkdocs build --strict` (a broken link, a missing
anchor or a reference that cannot be generated fails), and its reference pages are
generated from the code: every command, message, field and option is on them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from qddhand.cli import build_parser
from qddhand.proto import messages as m
from qddhand.services.shell.config import OPTIONS

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    mkdocs = Path(sys.executable).with_name("mkdocs")
    r = subprocess.run(
        [str(mkdocs), "build", "--strict", "-d", str(out)],
        cwd=ROOT,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def page(site: Path, uri: str) -> str:
    return (site / uri / "index.html").read_text()


def test_the_cli_reference_has_every_command(site):
    text = page(site, "reference/cli")
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert f"qddhand {name}" in text, name
        for action in p._actions:
            for flag in action.option_strings:
                assert flag in text, (name, flag)


def test_the_messages_reference_has_every_field(site):
    text = page(site, "reference/messages")
    for cls in m.ALL_MESSAGES:
        assert f'id="{cls.NAME}"' in text, cls.NAME
        for field in cls.json_schema()["properties"]:
            assert f"<code>{field}</code>" in text, (cls.NAME, field)


def test_the_configuration_reference_has_every_option(site):
    text = page(site, "reference/configuration")
    for o in OPTIONS:
        assert f"QDD_{o.name.upper()}" in text and "--" + o.name.replace("_", "-") in text


def test_the_api_reference_documents_every_public_name(site):
    import qddhand.api

    text = page(site, "reference/api")
    for name in qddhand.api.__all__:
        if name[0].isupper() and name not in ("FINGER", "FINGER_OR_NONE", "MAX_FINGERS", "TICK"):
            assert name in text, name


def test_the_changelog_states_the_current_wire_and_recording_versions():
    """CHANGELOG.md's unreleased section names every message's schema version and the
    recording format as the code has them (Keep a Changelog)."""
    from qddhand.recorder.format import RECORDING_FORMAT

    text = (ROOT / "CHANGELOG.md").read_text()
    unreleased = text.split("## [Unreleased]", 1)[1].split("\n## ", 1)[0]
    wire = ", ".join(f"{c.NAME} v{c.VERSION}" for c in m.ALL_MESSAGES)
    assert f"Wire contract: {wire}." in " ".join(unreleased.split())
    assert f"Recording format {RECORDING_FORMAT}." in unreleased
