"""``qddhand batch NAME --trials N --seed S --jobs J``: success rate over randomised trials.

The scenario's ``[random]`` table declares uniform ranges for dotted scenario keys::

    [random]
    "world.objects.ball.radius_m" = [0.020, 0.035]                  # scalar: [lo, hi]
    "world.objects.table.position_m" = [[0, 0, -0.03], [0, 0, 0.03]]  # array: [lo, hi]

Trial i draws its values from ``random.Random(f"{seed}:{i}")`` (the same seed gives the same
trials whatever ``--jobs``) and runs them as ``--set`` overrides on a stack of its own
(distinct hand id and router port), ``jobs`` stacks at a time. Prints a progress bar, the
success rate with its 95 % Wilson interval and the failure causes; saves every trial as
JSON (and a PNG of the trials over the first two randomised keys).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from services.errors import ConfigError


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


def failure_cause(verdict: Any, failed: str) -> str:
    """Short cause of a failed trial: the run error, or the judge's failed checks."""
    if failed:
        return f"error: {failed.splitlines()[0][:80]}"
    if verdict is None:
        return "no verdict"
    reason = verdict.reason
    if reason.startswith("failed: "):
        return reason[len("failed: ") :].split(";", 1)[0].strip()
    return reason[:80]


def run_batch(
    scenario: str,
    trials: int,
    *,
    seed: int = 0,
    jobs: int = 1,
    sets: Sequence[str] = (),
    timeout_s: float = 20.0,
    log_root: str = "logs/batch",
    progress: Callable[[int, int, int], None] | None = None,
) -> dict[str, Any]:
    """Run ``trials`` randomised trials; returns the JSON-able summary (see module doc)."""
    from qddhand.launcher import RunOptions, run
    from qddhand.scenario_check import check_scenario
    from services.shell.config import resolve
    from services.shell.params import hand_params

    base = dict(s.split("=", 1) for s in sets)
    params = hand_params(resolve("operator"))  # what the services will load
    sc = check_scenario(scenario, base, params)
    ranges = sc.raw.get("random", {})
    if not isinstance(ranges, dict):
        raise ConfigError(f"scenario {sc.name}: [random] must be a table")
    plan = [sample_overrides(ranges, seed, i) for i in range(trials)]
    for ov in plan[:1]:  # fail early on a bad range key or value
        check_scenario(scenario, {**dict(s.split("=", 1) for s in ov), **base}, params)
    tag = f"{time.strftime('%Y%m%d-%H%M%S')}_{sc.name}_{uuid.uuid4().hex[:6]}"
    results: list[dict[str, Any] | None] = [None] * trials
    lock = threading.Lock()
    done = [0, 0]

    def one(i: int) -> None:
        hid = f"b{uuid.uuid4().hex[:8]}"
        t0 = time.monotonic()
        res = run(
            RunOptions(
                scenario=scenario,
                hand_id=hid,
                seed=seed,
                sets=(*plan[i], *sets),
                record=False,
                log_dir=f"{log_root}/{tag}/trial{i:03d}",
                timeout_s=timeout_s,
                quiet=True,
            ),
            out=lambda s: None,
        )
        v = res.verdict
        passed = res.code == 0 and v is not None and v.passed
        row = {
            "trial": i,
            "overrides": plan[i],
            "passed": passed,
            "code": res.code,
            "reason": v.reason if v else "",
            "cause": "" if passed else failure_cause(v, res.failed),
            "metrics": dict(v.metrics) if v else {},
            "wall_s": round(time.monotonic() - t0, 2),
            "log_dir": res.log_dir,
        }
        with lock:
            results[i] = row
            done[0] += 1
            done[1] += passed
            if progress:
                progress(done[0], trials, done[1])

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        list(pool.map(one, range(trials)))
    rows = [r for r in results if r is not None]
    k = sum(r["passed"] for r in rows)
    lo, hi = wilson_interval(k, len(rows))
    return {
        "scenario": sc.name,
        "trials": len(rows),
        "seed": seed,
        "jobs": jobs,
        "sets": list(sets),
        "random": ranges,
        "successes": k,
        "success_rate": k / len(rows) if rows else 0.0,
        "wilson95": [lo, hi],
        "causes": dict(Counter(r["cause"] for r in rows if not r["passed"]).most_common()),
        "results": rows,
    }


def progress_bar(stream=sys.stderr) -> Callable[[int, int, int], None]:
    t0 = time.monotonic()

    def show(done: int, total: int, ok: int) -> None:
        w = 30
        n = round(w * done / total)
        el = time.monotonic() - t0
        eta = el / done * (total - done)
        stream.write(
            f"\r[{'#' * n}{'.' * (w - n)}] {done}/{total}  pass {ok}/{done}  "
            f"{el:.0f} s elapsed, ~{eta:.0f} s left"
        )
        if done == total:
            stream.write("\n")
        stream.flush()

    return show


def summary_table(s: Mapping[str, Any]) -> str:
    lo, hi = s["wilson95"]
    lines = [
        f"scenario {s['scenario']}: {s['successes']}/{s['trials']} passed",
        f"  success rate   {100 * s['success_rate']:.1f} %",
        f"  95 % CI        [{100 * lo:.1f} %, {100 * hi:.1f} %] (Wilson)",
    ]
    if s["causes"]:
        lines.append("  failure causes:")
        width = max(len(c) for c in s["causes"])
        for cause, n in s["causes"].items():
            lines.append(f"    {cause:<{width}}  {n}")
    return "\n".join(lines)


def _first_value(ov: str) -> float | None:
    v = json.loads(ov.split("=", 1)[1])
    if isinstance(v, list):
        v = [x for x in v if x] or [0.0]  # the varying element of an array
        v = v[-1]
    return float(v)


def save_plot(s: Mapping[str, Any], path: Path) -> Path | None:
    """Trials over the first two randomised keys, pass (o) / fail (x)."""
    rows = s["results"]
    if not rows or len(rows[0]["overrides"]) < 1:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [ov.split("=", 1)[0] for ov in rows[0]["overrides"]]
    ix, iy = 0, min(1, len(keys) - 1)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for passed, marker, color in ((True, "o", "tab:green"), (False, "x", "tab:red")):
        pts = [
            (_first_value(r["overrides"][ix]), _first_value(r["overrides"][iy]))
            for r in rows
            if r["passed"] == passed
        ]
        if pts:
            ax.scatter(
                *zip(*pts, strict=True), marker=marker, c=color, label="pass" if passed else "fail"
            )
    ax.set_xlabel(keys[ix])
    ax.set_ylabel(keys[iy])
    lo, hi = s["wilson95"]
    ax.set_title(
        f"{s['scenario']}: {s['successes']}/{s['trials']} "
        f"({100 * s['success_rate']:.0f} %, 95 % CI {100 * lo:.0f}-{100 * hi:.0f} %)"
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def cmd_batch(a: argparse.Namespace) -> int:
    sets = tuple(a.set or ())
    bad = [s for s in sets if "=" not in s]
    if bad:
        raise ConfigError(f"--set {bad[0]!r}: expected KEY=VALUE")
    if a.trials < 1 or a.jobs < 1:
        raise ConfigError("--trials and --jobs must be >= 1")
    s = run_batch(
        a.scenario,
        a.trials,
        seed=a.seed,
        jobs=a.jobs,
        sets=sets,
        timeout_s=a.timeout_s,
        progress=None if a.quiet else progress_bar(),
    )
    print(summary_table(s))
    out = Path(a.out or f"batch/{s['scenario']}_seed{a.seed}_n{a.trials}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(s, indent=2))
    print(f"results: {out}")
    if not a.no_plot:
        png = save_plot(s, out.with_suffix(".png"))
        if png:
            print(f"plot: {png}")
    return 0 if s["successes"] == s["trials"] else 1


def add_command(sub: Any) -> argparse.ArgumentParser:
    """Register ``batch`` on the CLI's subparsers (handler in ``fn``)."""
    s = sub.add_parser(
        "batch",
        help="success rate of a scenario over randomised trials",
        description=__doc__.split("\n\n", 1)[0],
    )
    s.add_argument("scenario", help="scenario name or path (with a [random] table)")
    s.add_argument("--trials", type=int, default=20, help="number of trials (default 20)")
    s.add_argument("--seed", type=int, default=0, help="picks the randomised values")
    s.add_argument("--jobs", type=int, default=1, help="stacks run in parallel (default 1)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every trial")
    s.add_argument("--out", help="JSON results path (default batch/NAME_seedS_nN.json)")
    s.add_argument("--timeout-s", type=float, default=20.0, help="per-wait timeout of a trial")
    s.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(fn=cmd_batch)
    return s
