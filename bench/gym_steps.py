"""Benchmark: qddhand.gym.HandEnv steps per second and reset time, against the same hand in
one process with no middleware.

Runs, in one invocation on this machine:
  1. the baseline: an in-process PyBullet loop of the press scenario's hand and world
     (services.physics.world.HandWorld), each env step five 1 ms ticks with the
     coordinator's Cartesian impedance on the true joint angles and the truth read once,
     as the env's reward reads it: steps/s;
  2. the env on its real multi-process stack (router, physics, two boards; the policy node
     in this process), ``--steps`` steps at 200 Hz control from a reset, ``--repeat``
     times: steps/s; and ``--resets`` resets, each after a few steps (the episode aborted,
     a fresh one started in the same processes): seconds per reset.
Prints medians, the env's real-time factor (steps/s / 200) and the ratio env / baseline.

    ./dev bench gym_steps [--steps 1000] [--repeat 3] [--resets 10] [--save]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from results import add_save_option, keep  # noqa: E402

CONTROL_HZ = 200.0


def baseline(steps: int) -> float:
    """Steps/s of the in-process loop (see the module docstring)."""
    from qddhand.hand_model.transmission import Differential
    from qddhand.scenarios.loader import load_scenario
    from qddhand.scenarios.world_spec import WorldSpec
    from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal, ImpedanceCore
    from qddhand.services.coordinator.tasks import make_task
    from qddhand.services.physics.world import HandWorld
    from qddhand.services.shell.config import resolve
    from qddhand.services.shell.params import hand_params

    scenario = load_scenario("press", {"duration_s": "60"})
    params = hand_params(resolve("operator"), scenario)
    spec = WorldSpec.from_dict(scenario.world, n_fingers=params.n_fingers)
    task = make_task(scenario.task, params.n_fingers)
    core, diff = ImpedanceCore(params), Differential.from_params(params)
    every = round(1.0 / (CONTROL_HZ * scenario.dt_s))
    with HandWorld(params, spec, scenario.dt_s) as world:
        t0 = time.perf_counter()
        k = 0
        for _ in range(steps):
            taus = []
            for f, (q, qdot) in enumerate(world.rotor_state()):
                theta, thetadot = diff.joint_from_motor(q), diff.joint_from_motor(qdot)
                kin = core.kin[f]
                jac = kin.jacobian(theta)
                est = FingerEstimate(theta, thetadot, kin.fk(theta), jac @ thetadot, jac)
                goal = FingerGoal("cartesian", tuple(est.x_m), task.k[f], task.b[f])
                taus.append(core.torques(f, est, goal))
            for _ in range(every):
                world.step(taus, k * scenario.dt_s)
                k += 1
            world.truth()
        return steps / (time.perf_counter() - t0)


def env_figures(steps: int, repeat: int, resets: int) -> tuple[list[float], list[float]]:
    """The env's steps/s per repeat and its reset times, s."""
    from qddhand.gym import HandEnv

    rates, reset_s = [], []
    duration = (steps + 10) / CONTROL_HZ
    with tempfile.TemporaryDirectory() as logs:
        env = HandEnv("press", overrides={"duration_s": duration}, log_dir=logs)
        try:
            for r in range(repeat):
                obs, _ = env.reset(seed=r)
                t0 = time.perf_counter()
                for _ in range(steps):
                    obs, *_ = env.step(obs["task_target_m"])
                rates.append(steps / (time.perf_counter() - t0))
                print(f"  env run {r + 1}: {rates[-1]:.0f} steps/s", flush=True)
            for i in range(resets):
                t0 = time.perf_counter()
                obs, _ = env.reset(seed=i)
                reset_s.append(time.perf_counter() - t0)
                for _ in range(3):
                    obs, *_ = env.step(obs["task_target_m"])
        finally:
            env.close()
    return rates, reset_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=1000, help="env steps per timed run")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of the env")
    ap.add_argument("--resets", type=int, default=10, help="timed resets")
    add_save_option(ap)
    a = ap.parse_args()
    if min(a.steps, a.repeat, a.resets) < 1:
        ap.error("--steps, --repeat and --resets must be >= 1")
    print(f"baseline: in-process PyBullet loop, {a.steps} steps x {a.repeat}", flush=True)
    base = statistics.median(baseline(a.steps) for _ in range(a.repeat))
    print(f"env: HandEnv('press') on its stack, {a.steps} steps x {a.repeat}", flush=True)
    rates, reset_s = env_figures(a.steps, a.repeat, a.resets)
    rate, reset = statistics.median(rates), statistics.median(reset_s)
    print(f"\n{'':28}{'median':>12}")
    print(f"{'baseline steps/s':28}{base:12.0f}")
    print(f"{'env steps/s':28}{rate:12.0f}   real-time factor {rate / CONTROL_HZ:.2f} at 200 Hz")
    print(f"{'env reset s':28}{reset:12.3f}   (max {max(reset_s):.3f})")
    print(f"\nratio env / baseline: {rate / base:.3f}")
    if a.save:
        keep(
            "gym_steps",
            "HandEnv steps/s at 200 Hz control (press) vs the same hand in one process",
            figure=f"{rate:.0f} steps/s, reset {reset:.3f} s",
            baseline=f"{base:.0f} steps/s",
            ratio=rate / base,
            extra={"steps_per_s": rates, "reset_s": reset_s, "baseline_steps_per_s": base},
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
