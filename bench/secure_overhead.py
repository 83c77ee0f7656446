"""Benchmark: what the secured profile costs against the open one, measured in one run.

For each profile (open: TCP, no authentication, no ACL; secure: TLS with mutual-TLS
certificates and the router's default-deny ACL), interleaved so that machine drift hits
both alike:
  1. a ping-pong through a router, the coordinator's command out and foc0's encoder
     reading back (median round trip);
  2. the full stack in lockstep on the press scenario, recorded (real-time factor).
Prints medians per profile and the secure/open ratios.

    ./dev bench secure_overhead [--repeat 3] [--duration 3] [--pings 2000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lockstep_rtf import REPO, pingpong, stack_run
from results import add_save_option, keep

from qddhand.certs import init_certs
from qddhand.services.shell.security.profile import every_identity

PROFILES = ("open", "secure")


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=3, help="rounds of both profiles")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated s per stack run")
    ap.add_argument("--pings", type=int, default=2000, help="round trips per ping-pong")
    add_save_option(ap)
    a = ap.parse_args()
    rtt: dict[str, list[float]] = {p: [] for p in PROFILES}
    rtf: dict[str, list[float]] = {p: [] for p in PROFILES}
    with tempfile.TemporaryDirectory() as d:
        certs = Path(d) / "certs"
        init_certs(certs, every_identity())
        env = {
            "open": {"QDD_PROFILE": "open"},
            "secure": {"QDD_PROFILE": "secure", "QDD_CERTS": str(certs), "QDD_AUTH": "mtls"},
        }
        for i in range(a.repeat):
            for p in PROFILES:
                print(f"round {i + 1}/{a.repeat}, {p}: ping-pong, stack run ...", flush=True)
                rtt[p].append(statistics.median(pingpong(a.pings, env[p])))
                n = i * len(PROFILES) + PROFILES.index(p)
                profile = ("--profile", p, "--certs", str(certs))
                run = stack_run(
                    REPO, a.duration, Path(d), f"{p}{n}", cli="qddhand", mode="auto", extra=profile
                )
                rtf[p].append(run["real_time_factor"])
    med_rtt = {p: statistics.median(v) for p, v in rtt.items()}
    med_rtf = {p: statistics.median(v) for p, v in rtf.items()}
    print()
    print(f"{'':28}{'open':>10}{'secure':>10}{'secure/open':>14}")
    print(
        f"{'round trip, median (us)':28}{med_rtt['open']:10.0f}{med_rtt['secure']:10.0f}"
        f"{med_rtt['secure'] / med_rtt['open']:14.2f}"
    )
    print(
        f"{'stack real-time factor':28}{med_rtf['open']:10.2f}{med_rtf['secure']:10.2f}"
        f"{med_rtf['secure'] / med_rtf['open']:14.2f}"
    )
    for p in PROFILES:
        rounds = ", ".join(f"{x:.0f} us / RTF {y:.2f}" for x, y in zip(rtt[p], rtf[p], strict=True))
        print(f"  {p:7} rounds: {rounds}")
    if a.save:
        keep(
            "secure_overhead",
            "median Zenoh round trip through a router in the secure profile (TLS, mutual-TLS, "
            "the router's ACL) against the open one",
            figure=f"{med_rtt['secure']:.0f} us round trip (secure)",
            baseline=f"{med_rtt['open']:.0f} us round trip (open)",
            ratio=med_rtt["secure"] / med_rtt["open"],
            extra={"stack_rtf_secure_vs_open": round(med_rtf["secure"] / med_rtf["open"], 3)},
        )


if __name__ == "__main__":
    main()
