"""The secured profile's credentials directory: its layout and the permission check.

Layout (0700): ``ca.crt`` and ``ca.key`` (the project CA), for each identity ``NAME.crt``,
``NAME.key`` and ``NAME.password``, and ``USERS`` (the router's ``user:password``
dictionary). Keys, passwords and the dictionary must be readable by their owner only;
``qddhand certs init`` (:mod:`qddhand.certs`) makes them so.
"""

from __future__ import annotations

from pathlib import Path

USERS = "users.txt"
SECRET_SUFFIXES = (".key", ".password")


def loose_files(directory: str | Path) -> list[str]:
    """Secret files of the directory that other users could read (should be none)."""
    d = Path(directory)
    bad = []
    for p in sorted(d.iterdir()):
        if (p.suffix in SECRET_SUFFIXES or p.name == USERS) and p.stat().st_mode & 0o077:
            bad.append(p.name)
    return bad
