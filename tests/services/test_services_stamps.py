"""The stamp clock (services.shell.stamps): its choice and config error, a stamp on another
clock refused with the operator's hint (freshness rule, recorder time base) and logged once
per CLOCK_LOG_S by the bus — pure code, no Zenoh."""

from __future__ import annotations

import logging
import time

import pytest

from qddhand.recorder.timebase import TimeBase
from qddhand.services.errors import ConfigError
from qddhand.services.shell import bus as busmod
from qddhand.services.shell.config import resolve
from qddhand.services.shell.health import InputStats
from qddhand.services.shell.log import service_log
from qddhand.services.shell.stamps import StampClock, is_off_clock, off_clock

S = 10**9


def test_the_stamp_clock_is_monotonic_unless_realtime_is_chosen():
    assert resolve("coordinator", env={}).stamp_clock == "monotonic"
    cfg = resolve("coordinator", env={"QDD_STAMP_CLOCK": "realtime"})
    assert cfg.stamp_clock == "realtime" and cfg.to_dict()["stamp_clock"] == "realtime"
    assert abs(StampClock("realtime").now_ns() - time.time_ns()) < S // 10
    assert abs(StampClock().now_ns() - time.monotonic_ns()) < S // 10
    with pytest.raises(ConfigError) as e:
        resolve("coordinator", env={"QDD_STAMP_CLOCK": "tai"})
    assert str(e.value) == (
        "invalid stamp_clock from environment QDD_STAMP_CLOCK: must be one of monotonic, realtime"
    )
    with pytest.raises(ValueError, match="monotonic, realtime"):
        StampClock("tai")


def test_qddhand_run_gives_its_stamp_clock_to_every_service(monkeypatch, capsys):
    from qddhand import cli, launcher

    monkeypatch.delenv("QDD_STAMP_CLOCK", raising=False)
    opts = launcher.RunOptions(scenario="press", clock="realtime", stamp_clock="realtime")
    env = launcher.stack_env(opts, 7447)
    assert env["QDD_STAMP_CLOCK"] == "realtime"
    services = launcher.stack_topology(opts, env, n_fingers=3)
    assert len(services) == 7  # router, physics, 3 boards, coordinator, recorder
    for spec in services.values():  # compose.yaml hands it to every service
        assert spec.environment["QDD_STAMP_CLOCK"] == "realtime", spec.name
    unset = launcher.RunOptions(scenario="press", clock="realtime")
    env = launcher.stack_env(unset, 7447)
    for spec in launcher.stack_topology(unset, env, n_fingers=2).values():
        assert spec.environment["QDD_STAMP_CLOCK"] == "monotonic", spec.name  # the default
    assert cli.main(["run", "press", "--stamp-clock", "realtime"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --stamp-clock needs --clock realtime (lockstep stamps control time)"]
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    assert "--stamp-clock {monotonic,realtime}" in capsys.readouterr().out


def test_a_stamp_on_another_clock_is_refused_with_what_to_do():
    now = 5000 * S
    assert off_clock(now + 59 * S, now, "monotonic") == ""  # a start-up backlog, or forged
    ahead = off_clock(now + 1000 * S, now, "monotonic")
    assert ahead.startswith("stamps 1000 s ahead of this host's stamp clock (monotonic)")
    assert "--stamp-clock realtime" in ahead and is_off_clock(ahead)
    behind = off_clock(now - 1000 * S, now, "realtime")
    assert "1000 s behind" in behind and "PTP or chrony" in behind
    s = InputStats(clock="monotonic")
    assert s.admit("a", now - 1000 * S, now) == off_clock(now - 1000 * S, now, "monotonic")
    assert is_off_clock(s.admit("a", now + 1000 * S, now)) and s.refused == 2
    assert s.admit("a", now - 2 * S, now) == "" and not is_off_clock(s.admit("a", now + S, now))


def test_the_recorder_time_base_on_realtime_stamps_is_wall_time():
    tb = TimeBase.realtime(wall_ns=1_800_000_000 * S, stamps=StampClock("realtime"))
    assert tb.to_log_ns == 0 and tb.log_ns(1_800_000_001 * S) == 1_800_000_001 * S
    d = tb.to_dict()
    assert d["stamp_clock"] == "realtime" and d["origin_log_ns"] == 1_800_000_000 * S
    assert d["log_time"] == "wall_epoch_ns" and d["t_ns_to_log_ns"] == 0
    assert abs(tb.now_ns() - time.time_ns()) < S // 10
    mono = TimeBase.realtime(monotonic_ns=500 * S, wall_ns=1_800_000_000 * S)
    assert mono.to_dict()["stamp_clock"] == "monotonic"
    why = mono.admit(1500 * S, 510 * S)
    assert "in the future; stamps 990 s ahead" in why and is_off_clock(why)
    assert not is_off_clock(mono.admit(0, 10 * S))  # before the session, but 10 s is no skew
    assert "stamp_clock" not in TimeBase.lockstep(1.0).to_dict()


def test_the_bus_logs_other_clock_refusals_once_per_period(caplog):
    bus = busmod.Bus.__new__(busmod.Bus)  # reject() is plain counting and logging
    bus.log = service_log("coordinator")
    bus.log.logger.propagate = True
    bus.rejected = bus.off_clock = 0
    bus._reject_logged, bus._clock_logged = 0.0, -busmod.CLOCK_LOG_S
    why = off_clock(1000 * S, 0, "monotonic")
    with caplog.at_level(logging.WARNING, logger="qddhand.coordinator"):
        for _ in range(50):
            bus.reject("hand/h0/finger/0/encoder", ValueError(why))
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [f"refused {why}"]
    assert bus.rejected == bus.off_clock == 50
