"""What a batch study runs and what its results say (pure: no process, no file).

A study is a scenario, a seed, ``trials`` trials per grid cell, a grid (``--grid KEY=V1,V2``,
the cross product of the keys' values, in the order given) and ``--set`` overrides for
every trial. Trial ``i`` is repetition ``r = i % trials`` of cell ``i // trials``; its
``[random]`` values come from ``random.Random(f"{seed}:{r}")`` whatever runs it, where and
in what order, so every cell sees the same ``trials`` draws (cells differ only by their grid
values). A grid key that is also randomised takes the grid's value (the draw of it is still
made, so that the other draws stay the same).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import random
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

from qddhand.services.errors import ConfigError

STATUSES = ("pass", "fail", "error")


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _toml_value(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v))


def _draw(lo: Any, hi: Any, rng: random.Random, key: str) -> Any:
    if isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi):
        return [_draw(a, b, rng, key) for a, b in zip(lo, hi, strict=True)]
    if isinstance(lo, int | float) and isinstance(hi, int | float):
        return lo if lo == hi else rng.uniform(float(lo), float(hi))
    raise ConfigError(f"[random] {key}: expected [lo, hi] numbers or arrays (got {lo!r}, {hi!r})")


def sample_overrides(ranges: Mapping[str, Any], seed: int, trial: int) -> list[str]:
    """The ``KEY=VALUE`` overrides of one trial, drawn in sorted key order."""
    rng = random.Random(f"{seed}:{trial}")
    out = []
    for key in sorted(ranges):
        r = ranges[key]
        if not isinstance(r, list) or len(r) != 2:
            raise ConfigError(f"[random] {key}: expected [lo, hi] (got {r!r})")
        out.append(f"{key}={_toml_value(_draw(r[0], r[1], rng, key))}")
    return out


def split_values(text: str) -> list[str]:
    """``1,[2,3],"a,b"`` -> ``["1", "[2,3]", '"a,b"']``: commas outside brackets and quotes."""
    out, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(specs: Sequence[str], sets: Sequence[str] = ()) -> tuple[tuple[str, tuple], ...]:
    """``--grid KEY=V1,V2,...`` options -> ((key, (value text, ...)), ...); ConfigError on a
    malformed one (the values themselves are checked against the scenario by the caller)."""
    set_keys = {s.split("=", 1)[0] for s in sets}
    grid: dict[str, tuple[str, ...]] = {}
    for spec in specs:
        key, eq, text = spec.partition("=")
        key = key.strip()
        values = tuple(split_values(text)) if eq else ()
        if not key or not values or not all(values):
            raise ConfigError(f"--grid {spec!r}: expected KEY=V1,V2,... (no empty value)")
        if key in grid:
            raise ConfigError(f"--grid {key}: given twice (put all its values in one --grid)")
        if key in set_keys:
            raise ConfigError(f"--grid {key}: also given with --set (a swept key varies)")
        if len(set(values)) < len(values):
            raise ConfigError(f"--grid {spec!r}: a value is given twice")
        grid[key] = values
    return tuple(grid.items())


@dataclasses.dataclass(frozen=True)
class Trial:
    index: int
    cell: dict[str, str]  # grid key -> value text
    rep: int  # repetition within its cell (picks the random draws)
    overrides: list[str]  # KEY=VALUE: the draws, then the cell's values


@dataclasses.dataclass(frozen=True)
class Study:
    """The definition of a study: what its results file's header holds and ``--resume``
    compares (how many jobs or which backend ran it is not part of it)."""

    scenario: str
    scenario_sha256: str
    seed: int
    trials: int  # per grid cell
    grid: tuple[tuple[str, tuple[str, ...]], ...] = ()
    sets: tuple[str, ...] = ()
    random: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def definition(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "scenario_sha256": self.scenario_sha256,
            "seed": self.seed,
            "trials": self.trials,
            "grid": {k: list(v) for k, v in self.grid},
            "sets": list(self.sets),
            "random": dict(self.random),
        }

    @classmethod
    def from_definition(cls, d: Mapping[str, Any]) -> Study:
        """The study a results file's header defines (the inverse of :meth:`definition`)."""
        try:
            grid = tuple((k, tuple(v)) for k, v in d["grid"].items())
            return cls(
                d["scenario"], d["scenario_sha256"], d["seed"], d["trials"], grid,
                tuple(d["sets"]), d["random"],
            )  # fmt: skip
        except (KeyError, TypeError, AttributeError) as e:
            raise ConfigError(f"not a study definition ({type(e).__name__}: {e})") from None

    @property
    def keys(self) -> list[str]:
        return [k for k, _ in self.grid]

    @functools.cached_property
    def cells(self) -> list[dict[str, str]]:
        """Every grid cell (key -> value text), the last key varying fastest."""
        values = [v for _, v in self.grid]
        return [dict(zip(self.keys, vs, strict=True)) for vs in itertools.product(*values)]

    @property
    def total(self) -> int:
        return len(self.cells) * self.trials

    def trial(self, i: int) -> Trial:
        cells = self.cells
        cell, rep = cells[i // self.trials], i % self.trials
        ov = dict(s.split("=", 1) for s in sample_overrides(self.random, self.seed, rep))
        ov.update(cell)
        return Trial(i, cell, rep, [f"{k}={v}" for k, v in ov.items()])


def differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """The fields where two study definitions differ."""
    return [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def tally(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Pass / fail / error counts, the success rate over the judged trials (errors are not
    outcomes of the scenario) with its Wilson interval, and the causes of the others."""
    n = Counter(r["status"] for r in rows)
    judged = n["pass"] + n["fail"]
    return {
        "trials": len(rows),
        **{s: n[s] for s in STATUSES},
        "successes": n["pass"],
        "success_rate": n["pass"] / judged if judged else 0.0,
        "wilson95": list(wilson_interval(n["pass"], judged)),
        "causes": dict(Counter(r["cause"] for r in rows if r["status"] != "pass").most_common()),
    }


def by_cell(study: Study, rows: Sequence[Mapping[str, Any]]) -> list[tuple[dict, list]]:
    """(cell, its rows) for every grid cell, in grid order."""
    groups: dict[tuple, list] = {tuple(c.values()): [] for c in study.cells}
    for r in rows:
        groups[tuple(r["cell"][k] for k in study.keys)].append(r)
    return [(dict(zip(study.keys, vs, strict=True)), g) for vs, g in groups.items()]


def progress_figures(
    rows: Sequence[Mapping[str, Any]],
    total: int,
    session: Sequence[Mapping[str, Any]],
    elapsed_s: float,
) -> dict[str, Any]:
    """Where a study stands: trials done of ``total``, pass rate so far, trials per minute
    and ETA (from this session's ``session`` rows over ``elapsed_s``), trials per worker."""
    t = tally(rows)
    per_min = 60.0 * len(session) / elapsed_s if session and elapsed_s > 0 else 0.0
    left = total - len(rows)
    return {
        "done": len(rows),
        "total": total,
        **{s: t[s] for s in STATUSES},
        "pass_rate": round(t["success_rate"], 4) if t["pass"] + t["fail"] else None,
        "trials_per_min": round(per_min, 2),
        "eta_s": round(60.0 * left / per_min) if per_min else None,
        "elapsed_s": round(elapsed_s, 1),
        "workers": dict(sorted(Counter(r["worker"] for r in session).items())),
    }
