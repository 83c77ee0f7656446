"""services.shell.config.resolve: flag > env > file > default, and every refusal."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from qddhand.hand_model.params import MAX_FINGERS
from qddhand.services.errors import ConfigError, ServiceError
from qddhand.services.shell import config as c
from qddhand.services.shell import pacer
from qddhand.services.shell.topology import service_graph


def _args(**kw: object) -> argparse.Namespace:
    return argparse.Namespace(**kw)


def _toml(tmp_path: Path, text: str, name: str = "cfg.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _error(
    service: str = "physics",
    args: argparse.Namespace | None = None,
    env: dict | None = None,
    finger: int | None = None,
) -> str:
    with pytest.raises(ConfigError) as ei:
        c.resolve(service, args, env=env or {}, finger=finger)
    assert isinstance(ei.value, ServiceError)
    msg = str(ei.value)
    assert "\n" not in msg
    return msg


def _nodes(sched: str | None = None) -> list[tuple[str, int | None]]:
    """(service, finger) of every node of compose.yaml's graph (every profile)."""
    graph = service_graph("", None, MAX_FINGERS)
    return [
        (n.name.rstrip("0123456789") if n.finger is not None else n.name, n.finger)
        for n in graph.nodes.values()
        if sched is None or n.sched == sched
    ]


def test_auto_mode_links_the_graphs_nodes_directly_in_the_open_profile_only() -> None:
    for service, finger in _nodes():
        assert c.resolve(service, env={}, finger=finger).mode == "peer"
    assert c.resolve("router", env={}).mode == "client"  # a process, not a node
    assert c.resolve("operator", env={}).mode == "client"  # tools go through the router
    secure = {"QDD_PROFILE": "secure"}
    assert c.resolve("physics", env=secure).mode == "client"  # the ACL sees every link
    assert c.resolve("physics", env={"QDD_MODE": "client"}).mode == "client"


def test_auto_nice_lowers_only_what_no_loop_waits_for() -> None:
    assert {s for s, _ in _nodes("background")} == {"recorder", "viewer"}
    for service, finger in _nodes("background"):
        assert c.resolve(service, env={}, finger=finger).nice == 10
    for service in ("physics", "coordinator", "router", "operator"):
        assert c.resolve(service, env={}).nice == 0
    assert c.resolve("foc", env={}, finger=0).nice == 0
    assert c.resolve("recorder", env={"QDD_NICE": "0"}).nice == 0
    # realtime loops under FIFO come first anyway: the recorder keeps up at nice 0
    assert c.resolve("recorder", env={"QDD_CLOCK": "realtime", "QDD_RT_PRIORITY": "50"}).nice == 0
    realtime_normal = {"QDD_CLOCK": "realtime", "QDD_RT_PRIORITY": "0"}
    assert c.resolve("recorder", env=realtime_normal).nice == 10
    assert c.resolve("physics", env={"QDD_NICE": "5"}).nice == 5


def test_defaults() -> None:
    cfg = c.resolve("physics", env={})
    for o in c.OPTIONS:
        if o.name not in ("mode", "nice", "rt_priority"):  # auto: resolved (tests above)
            assert getattr(cfg, o.name) == o.default, o.name
        assert cfg.sources[o.name] == "default"
    assert cfg.name == "physics"
    assert cfg.finger is None
    assert cfg.overrides() == {}
    assert "sources" not in cfg.to_dict()
    assert cfg.to_dict()["hand_id"] == "h0"


def test_resolve_uses_os_environ_when_env_is_none(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("QDD_HAND_ID", "fromenv")
    assert c.resolve("physics").hand_id == "fromenv"


@pytest.mark.parametrize(
    ("option", "values"),
    [
        # (file TOML, value it gives, env value, flag value)
        ("hand_id", ('hand_id = "file"', "file", "env", "flag")),
        ("seed", ("seed = 1", 1, "2", "3")),
        ("clock", ('clock = "realtime"', "realtime", "lockstep", "realtime")),
        ("timeout_s", ("timeout_s = 1.5", 1.5, "2.5", "3.5")),
        ("record", ("record = false", False, "true", "no")),
        ("scenario", ('scenario = "hold"', "hold", "press", "x.toml")),
    ],
)
def test_precedence_flag_env_file_default(tmp_path: Path, option: str, values: tuple) -> None:
    file_text, file_v, env_v, flag_v = values
    path = _toml(tmp_path, file_text)
    env_name = "QDD_" + option.upper()
    opt = next(o for o in c.OPTIONS if o.name == option)

    full = c.resolve("physics", _args(config=path, **{option: flag_v}), env={env_name: env_v})
    assert getattr(full, option) == opt.parse(flag_v)
    assert full.sources[option].startswith("flag --")

    no_flag = c.resolve("physics", _args(config=path), env={env_name: env_v})
    assert getattr(no_flag, option) == opt.parse(env_v)
    assert no_flag.sources[option] == f"environment {env_name}"

    file_only = c.resolve("physics", _args(config=path), env={})
    assert getattr(file_only, option) == file_v
    assert file_only.sources[option] == f"config file {path}"

    default = c.resolve("physics", _args(), env={})
    assert getattr(default, option) == opt.default
    assert default.sources[option] == "default"


def test_config_file_from_env_and_flag_wins(tmp_path: Path) -> None:
    a = _toml(tmp_path, 'hand_id = "a"', "a.toml")
    b = _toml(tmp_path, 'hand_id = "b"', "b.toml")
    assert c.resolve("physics", env={"QDD_CONFIG": a}).hand_id == "a"
    assert c.resolve("physics", _args(config=b), env={"QDD_CONFIG": a}).hand_id == "b"


def test_empty_env_value_is_unset(tmp_path: Path) -> None:
    path = _toml(tmp_path, 'clock = "realtime"')
    cfg = c.resolve("physics", _args(config=path), env={"QDD_CLOCK": ""})
    assert cfg.clock == "realtime"


def test_lists_and_sets(tmp_path: Path) -> None:
    path = _toml(
        tmp_path,
        'connect = ["tcp/10.0.0.1:7447", "udp/10.0.0.2:7447"]\n'
        'set = ["task.k=1", "duration_s=2"]\n',
    )
    cfg = c.resolve("physics", _args(config=path), env={})
    assert cfg.connect == ("tcp/10.0.0.1:7447", "udp/10.0.0.2:7447")
    assert cfg.set == ("task.k=1", "duration_s=2")
    assert cfg.overrides() == {"task.k": "1", "duration_s": "2"}
    env = {"QDD_CONNECT": " tcp/a:1 , quic/b:2,", "QDD_SET": "a=1; b.c = x=y ;"}
    cfg = c.resolve("physics", env=env)
    assert cfg.connect == ("tcp/a:1", "quic/b:2")
    assert cfg.overrides() == {"a": "1", "b.c ": " x=y"}
    # repeated --set flags (argparse append) are joined
    cfg = c.resolve("physics", _args(set=["a=1", "b=2"]), env={"QDD_SET": "z=9"})
    assert cfg.overrides() == {"a": "1", "b": "2"}


@pytest.mark.parametrize("word", ["1", "true", "YES", "On"])
def test_bool_true(word: str) -> None:
    assert c.resolve("physics", env={"QDD_RECORD": word}).record is True


@pytest.mark.parametrize("word", ["0", "false", "No", "OFF"])
def test_bool_false(word: str) -> None:
    assert c.resolve("physics", env={"QDD_RECORD": word}).record is False


def test_foc_finger() -> None:
    cfg = c.resolve("foc", env={}, finger=1)
    assert cfg.finger == 1
    assert cfg.name == "foc1"
    for bad in (None, -1, 8):
        msg = _error("foc", finger=bad)
        assert "--finger" in msg


@pytest.mark.parametrize(
    ("option", "value", "accepted"),
    [
        ("connect", "http://x:1", "Zenoh endpoint"),
        ("connect", "tcp/", "Zenoh endpoint"),
        ("connect", "127.0.0.1:7447", "Zenoh endpoint"),
        ("clock", "warp", "lockstep, realtime"),
        ("mode", "router", "auto, client, peer"),
        ("log_level", "loud", "debug"),
        ("timeout_s", "-1", "> 0"),
        ("timeout_s", "0", "> 0"),
        ("timeout_s", "nan", "> 0"),
        ("timeout_s", "soon", "soon"),
        ("startup_timeout_s", "-0.5", "> 0"),
        ("health_hz", "0", "> 0"),
        ("hand_id", "a/b", "hand id"),
        ("hand_id", "x" * 33, "hand id"),
        ("hand_id", "*", "hand id"),
        ("record", "maybe", "true or false"),
        ("nice", "20", "0 to 19"),
        ("nice", "-1", "0 to 19"),
        ("nice", "low", "low"),
        ("seed", "1.5", "1.5"),
        ("set", "novalue", "key=value"),
    ],
)
def test_invalid_env_value_names_option_and_source(option: str, value: str, accepted: str) -> None:
    env_name = "QDD_" + option.upper()
    msg = _error(env={env_name: value})
    assert msg.startswith(f"invalid {option} from environment {env_name}: "), msg
    assert accepted in msg


def test_invalid_flag_value_names_flag() -> None:
    msg = _error(args=_args(clock="warp"))
    assert msg.startswith("invalid clock from flag --clock"), msg
    msg = _error(args=_args(connect="bogus"), env={"QDD_CONNECT": "tcp/ok:1"})
    assert "from flag --connect" in msg


def test_invalid_file_value_names_file(tmp_path: Path) -> None:
    path = _toml(tmp_path, "timeout_s = -3\n")
    msg = _error(args=_args(config=path))
    assert msg.startswith(f"invalid timeout_s from config file {path}: must be > 0"), msg
    path = _toml(tmp_path, 'hand_id = "a b"\n', "h.toml")
    assert f"invalid hand_id from config file {path}" in _error(env={"QDD_CONFIG": path})
    path = _toml(tmp_path, "clock = 3\n", "c.toml")
    assert "invalid clock from config file" in _error(args=_args(config=path))


def test_flag_overrides_an_invalid_env_value() -> None:
    # a lower-precedence invalid value is not validated when a higher one replaces it
    cfg = c.resolve("physics", _args(clock="realtime"), env={"QDD_CLOCK": "warp"})
    assert cfg.clock == "realtime"


def test_invalid_flag_source_uses_real_flag_spelling() -> None:
    msg = _error(args=_args(timeout_s="-1"))
    assert "flag --timeout-s" in msg, msg


def test_unknown_key_in_file(tmp_path: Path) -> None:
    path = _toml(tmp_path, 'hand_id = "h1"\ncolour = "red"\n')
    msg = _error(args=_args(config=path))
    assert path in msg
    assert "'colour'" in msg
    assert "hand_id" in msg  # lists the known options


def test_non_toml_file(tmp_path: Path) -> None:
    path = _toml(tmp_path, "this is = = not toml [")
    msg = _error(args=_args(config=path))
    assert path in msg
    assert "not valid TOML" in msg
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    assert "not valid TOML" in _error(env={"QDD_CONFIG": str(binary)})


def test_missing_file(tmp_path: Path) -> None:
    path = str(tmp_path / "nope.toml")
    msg = _error(args=_args(config=path))
    assert path in msg
    assert "does not exist" in msg
    assert "does not exist" in _error(env={"QDD_CONFIG": str(tmp_path)})  # a directory


def test_add_arguments_round_trip() -> None:
    p = argparse.ArgumentParser()
    c.add_arguments(p)
    a = p.parse_args(["--hand-id", "h7", "--timeout-s", "2", "--set", "a=1", "--set", "b=2"])
    cfg = c.resolve("coordinator", a, env={"QDD_HAND_ID": "env"})
    assert cfg.hand_id == "h7"
    assert cfg.timeout_s == 2.0
    assert cfg.set == ("a=1", "b=2")
    help_text = p.format_help()
    assert "QDD_HAND_ID" in help_text
    assert "tcp/127.0.0.1:7447" in help_text


def test_add_arguments_subset() -> None:
    p = argparse.ArgumentParser()
    c.add_arguments(p, names=("hand_id", "connect"))
    flags = {a.dest for a in p._actions}
    assert {"config", "hand_id", "connect"} <= flags
    assert "clock" not in flags


def test_rt_priority_is_a_fifo_priority_or_0() -> None:
    assert c.resolve("foc", env={"QDD_RT_PRIORITY": "50"}, finger=0).rt_priority == 50
    assert c.resolve("foc", env={}, finger=0).rt_priority == 0  # lockstep: normal (§9)
    realtime = {"QDD_CLOCK": "realtime"}
    auto = c.resolve("foc", env=realtime, finger=0).rt_priority
    assert auto == pacer.auto_rt_priority("realtime")  # 50 where the loops fit, else 0
    assert pacer.auto_rt_priority("realtime", cpus=8) == 50  # ros2_control's default
    assert pacer.auto_rt_priority("realtime", cpus=2) == 0  # 4 busy loops on 2 cores
    assert pacer.auto_rt_priority("lockstep", cpus=8) == 0
    assert c.resolve("foc", env={**realtime, "QDD_RT_PRIORITY": "0"}, finger=0).rt_priority == 0
    for bad in ("100", "-1", "high"):
        msg = _error("foc", env={"QDD_RT_PRIORITY": bad}, finger=0)
        assert "rt_priority" in msg or "RT_PRIORITY" in msg, msg
