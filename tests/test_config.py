"""Launch configuration: the demo file loads; bad files fail with ConfigError naming the key."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from services.servo_bridge import servo_map
from shared import toml_config
from shared.config import DEFAULT_CONFIG, ROOT, Config, ConfigError, load
from shared.laws import LAWS
from shared.wall import WallSpecError, load_spec

DEMO_TEXT = DEFAULT_CONFIG.read_text()


def write(tmp_path: Path, text: str, name: str = "launch.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def edited(old: str, new: str) -> str:
    """The demo file with one line replaced; fails loudly if the line is not there."""
    assert DEMO_TEXT.count(old) == 1, f"demo.toml no longer contains {old!r} exactly once"
    return DEMO_TEXT.replace(old, new)


def load_error(path: Path) -> str:
    with pytest.raises(ConfigError) as info:
        load(path)
    msg = str(info.value)
    assert str(path) in msg, f"message does not name the file: {msg}"
    return msg


def test_demo_loads() -> None:
    cfg = load(DEFAULT_CONFIG)
    assert isinstance(cfg, Config)
    assert cfg.path == str(DEFAULT_CONFIG) and cfg.source == DEMO_TEXT
    assert cfg.run.name == "demo" and cfg.run.time_mode == "lockstep" and cfg.run.seed == 0
    assert cfg.robot.urdf_path == ROOT / "shared/robots/phantomx_reactor.urdf" and cfg.robot.urdf_path.is_file()
    assert cfg.robot.initial_position == {"gripper": 0.02}
    assert cfg.robot.armature == {"shoulder_yaw": 1e-3, "shoulder_pitch": 2e-3, "elbow_pitch": 2e-3,
                                  "wrist_pitch": 1e-3, "wrist_roll": 1e-3, "gripper": 0.05}
    assert all(isinstance(v, float) for v in cfg.robot.armature.values())
    assert cfg.sim.physics_dt_s == 0.001
    assert (cfg.controller.law, cfg.controller.gains, cfg.controller.state_every) == ("ctc", "kp2", 10)
    assert (cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk) == (2.26, 8.0, 80.0)
    assert cfg.planner.sequences["demo"][0] == "home" and cfg.planner.sequences["demo"][-1] == "home"
    assert set(cfg.planner.sequences["demo"]) <= set(cfg.planner.poses)
    assert cfg.planner.poses["pick"]["elbow_pitch"] == -0.1035
    assert cfg.planner.poses["grip"] == {"gripper": 0.0}
    assert cfg.launch.services == ["router", "recorder", "sim", "controller", "planner", "state_publisher"]


def test_default_path_is_the_demo() -> None:
    assert load().source == DEMO_TEXT


def test_integer_is_accepted_for_a_float(tmp_path: Path) -> None:
    cfg = load(write(tmp_path, edited("max_acceleration = 8.0", "max_acceleration = 8")))
    assert cfg.planner.max_acceleration == 8.0 and isinstance(cfg.planner.max_acceleration, float)


def test_empty_file_gives_defaults(tmp_path: Path) -> None:
    cfg = load(write(tmp_path, ""))
    assert cfg == Config(source="", path=str(tmp_path / "launch.toml"))


@pytest.mark.parametrize(("old", "new", "key"), [
    ('time_mode = "lockstep"', 'time_mode = "lockstep"\nspeed = 2', "speed"),
    ("[sim]\n", "[sim]\nphysics_hz = 1000\n", "physics_hz"),
    ("[recorder]\n", "[recorder]\ncompresion = \"zstd\"\n", "compresion"),
    ("[run]\n", "[rnu]\nx = 1\n[run]\n", "rnu"),
])
def test_unknown_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    msg = load_error(write(tmp_path, edited(old, new)))
    assert re.search(rf"unknown key\(s\) \['{key}'\]", msg), msg


@pytest.mark.parametrize(("old", "new", "key", "expected"), [
    ("seed = 0", 'seed = "zero"', "run.seed", "integer"),
    ("seed = 0", "seed = 1.5", "run.seed", "integer"),
    ("seed = 0", "seed = true", "run.seed", "integer"),
    ("max_velocity = 2.26", 'max_velocity = "fast"', "planner.max_velocity", "number"),
    ("max_velocity = 2.26", "max_velocity = false", "planner.max_velocity", "number"),
    ('law = "ctc"', "law = 3", "controller.law", "str"),
    ('namespace = ""', 'namespace = ["mason"]', "bus.namespace", "str"),
    ("domain_id = 0", 'domain_id = "0"', "bus.domain_id", "integer"),
    ('connect = ["tcp/127.0.0.1:7447"]', 'connect = "tcp/127.0.0.1:7447"', "bus.connect", "list"),
    ('connect = ["tcp/127.0.0.1:7447"]', "connect = [7447]", r"bus.connect\[0\]", "str"),
    ("initial_position = { gripper = 0.02 }", 'initial_position = { gripper = "open" }',
     "robot.initial_position.gripper", "number"),
    ("armature = {", "armature = 1.0 #", "robot.armature", "table"),
    ('demo = ["home"', 'demo = "home" #', "planner.sequences.demo", "list"),
    ("[sim]\nphysics_dt_s = 0.001\n", "", "sim", "table"),
])
def test_wrong_type(tmp_path: Path, old: str, new: str, key: str, expected: str) -> None:
    text = edited(old, new)
    if key == "sim":
        text = "sim = 1\n" + text          # a top-level key, so before the first table
    msg = load_error(write(tmp_path, text))
    assert re.search(rf"(^|: ){key} must be an? {expected}\b", msg), msg


@pytest.mark.parametrize("mode", ["fast", "Lockstep", "", "real-time"])
def test_bad_time_mode(tmp_path: Path, mode: str) -> None:
    msg = load_error(write(tmp_path, edited('time_mode = "lockstep"', f'time_mode = "{mode}"')))
    assert "run.time_mode" in msg and repr(mode) in msg, msg


def test_realtime_time_mode_is_accepted(tmp_path: Path) -> None:
    assert load(write(tmp_path, edited('time_mode = "lockstep"', 'time_mode = "realtime"'))).run.time_mode == "realtime"


def test_sequence_naming_an_unknown_pose(tmp_path: Path) -> None:
    text = edited('"place", "release"', '"plaice", "release"')
    msg = load_error(write(tmp_path, text))
    assert "planner.sequences.demo" in msg and "'plaice'" in msg, msg
    assert "above_pick" in msg, f"message does not list the known poses: {msg}"


def test_other_bad_values_name_their_key(tmp_path: Path) -> None:
    for old, new, key in [('law = "ctc"', 'law = "lqr"', "controller.law"),
                          ("state_every = 10", "state_every = 0", "controller.state_every"),
                          ("state_every = 10", "state_every = 10\nsettle_velocity_rad_s = -0.1",
                           "controller.settle_velocity_rad_s"),
                          ("state_every = 10", "state_every = 10\nsettle_dwell_s = 2.0", "controller.settle_dwell_s"),
                          ("physics_dt_s = 0.001", "physics_dt_s = 0.5", "sim.physics_dt_s"),
                          ("max_jerk = 80.0", "max_jerk = -1.0", "planner.max_jerk"),
                          ('namespace = ""', 'namespace = "mason"', "bus.namespace"),
                          ('namespace = ""', 'namespace = "/1st"', "bus.namespace"),
                          ("domain_id = 0", "domain_id = 300", "bus.domain_id"),
                          ("domain_id = 0", "domain_id = 0\nblock_timeout_s = 0", "bus.block_timeout_s"),
                          ("domain_id = 0", "domain_id = 0\nloop_queue_messages = 0", "bus.loop_queue_messages"),
                          ("[recorder]\n", "[recorder]\nmax_queue_bytes = 1000\n", "recorder.max_queue_bytes"),
                          ('services = ["router", "recorder", "sim", "controller", "planner", "state_publisher"]',
                           'services = ["router", "gui"]', "launch.services")]:
        msg = load_error(write(tmp_path, edited(old, new)))
        assert key in msg, (key, msg)


def test_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "launch.toml"
    msg = load_error(missing)
    assert "cannot read config" in msg, msg


def test_directory_instead_of_file(tmp_path: Path) -> None:
    msg = load_error(tmp_path)
    assert "cannot read config" in msg, msg


@pytest.mark.parametrize("text", ["[run\nname = 1", "name = ", "[run]\nname = 'a'\n[run]\nname = 'b'", "x = [1, 2"])
def test_invalid_toml(tmp_path: Path, text: str) -> None:
    msg = load_error(write(tmp_path, text))
    assert "not valid TOML" in msg, msg


def test_missing_urdf_path(tmp_path: Path) -> None:
    gone = tmp_path / "robots" / "missing.urdf"
    msg = load_error(write(tmp_path, edited('urdf = "shared/robots/phantomx_reactor.urdf"', f'urdf = "{gone}"')))
    assert "robot.urdf" in msg and str(gone) in msg and "does not exist" in msg, msg
    rel = load_error(write(tmp_path, edited('urdf = "shared/robots/phantomx_reactor.urdf"',
                                            'urdf = "shared/robots/nope.urdf"')))
    assert "robot.urdf" in rel and str(ROOT / "shared/robots/nope.urdf") in rel, rel


def test_absolute_urdf_path_is_used(tmp_path: Path) -> None:
    copy = tmp_path / "arm.urdf"
    copy.write_text((ROOT / "shared/robots/phantomx_reactor.urdf").read_text())
    cfg = load(write(tmp_path, edited('urdf = "shared/robots/phantomx_reactor.urdf"', f'urdf = "{copy}"')))
    assert cfg.robot.urdf_path == copy


def test_ros_domain_id_from_the_environment_takes_the_domains_place(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path, edited("domain_id = 0", "domain_id = 3"))
    assert load(path).bus.domain_id == 3
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert load(path).bus.domain_id == 42
    for bad in ("x", "-1", "233"):
        monkeypatch.setenv("ROS_DOMAIN_ID", bad)
        msg = load_error(path)
        assert "ROS_DOMAIN_ID" in msg and repr(bad) in msg, msg


# --- the one TOML loader (shared/toml_config.py) ------------------------------------------------

@dataclass
class _Inner:
    count: int
    label: str = "x"


@dataclass
class _Outer:
    scale: float = 1.0
    limit: int | None = None
    inner: _Inner = field(default_factory=lambda: _Inner(1))
    items: list[_Inner] = field(default_factory=list)
    by_kind: dict[str, object] = field(default_factory=dict, metadata=toml_config.keyed({"a": _Inner}))
    text: str = field(default="", metadata=toml_config.NOT_IN_FILE)


@pytest.mark.parametrize(("data", "message"), [
    ({"scal": 2.0}, "top level: unknown key(s) ['scal']; known: ['by_kind', 'inner', 'items', 'limit', 'scale']"),
    ({"text": "set"}, "top level: unknown key(s) ['text']; known: ['by_kind', 'inner', 'items', 'limit', 'scale']"),
    ({"inner": {"label": "y"}}, "inner: missing key(s) ['count']"),
    ({"inner": {"count": 1, "colour": 2}}, "inner: unknown key(s) ['colour']; known: ['count', 'label']"),
    ({"inner": {"count": 1.5}}, "inner.count must be an integer, not 1.5"),
    ({"inner": 3}, "inner must be a table"),
    ({"scale": "big"}, "scale must be a number, not 'big'"),
    ({"limit": 2.5}, "limit must be an integer, not 2.5"),
    ({"items": [{"count": 1}, {"count": "two"}]}, "items[1].count must be an integer, not 'two'"),
    ({"by_kind": {"b": {"count": 1}}}, "by_kind: unknown key(s) ['b']; known: ['a']"),
    ({"by_kind": {"a": {"cont": 1}}}, "by_kind.a: unknown key(s) ['cont']; known: ['count', 'label']"),
])
def test_the_loader_names_the_section_the_key_and_what_is_expected(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        toml_config.build(_Outer, data, "")
    assert str(info.value) == message


def test_the_loader_builds_typed_values_and_raises_the_callers_error() -> None:
    built = toml_config.build(_Outer, {"scale": 2, "limit": 3, "items": [{"count": 4}], "by_kind": {"a": {"count": 5}}},
                              "")
    assert built == _Outer(2.0, 3, _Inner(1), [_Inner(4)], {"a": _Inner(5)})
    assert isinstance(built.scale, float)

    class MapError(ConfigError):
        pass

    with pytest.raises(MapError, match=r"^f.toml: inner: missing key\(s\) \['count'\]$"):
        toml_config.build_file(_Outer, {"inner": {}}, "f.toml", MapError)


@pytest.mark.parametrize("misspelt", [True, False])
def test_a_misspelt_key_in_a_law_section_names_the_laws_known_keys(tmp_path: Path, misspelt: bool) -> None:
    """Every law of the one table: [controller.law_settings.<law>] takes exactly its settings' fields."""
    for name, law in LAWS.items():
        keys = sorted(f.name for f in dataclasses.fields(law.settings))
        wrong = (keys[0][:-1] + "x") if keys and misspelt else "no_such_key"
        msg = load_error(write(tmp_path, DEMO_TEXT + f"\n[controller.law_settings.{name}]\n{wrong} = 1.0\n"))
        known = f"known: {keys}" if keys else "this section takes no keys"
        assert f"controller.law_settings.{name}: unknown key(s) ['{wrong}']; {known}" in msg, msg


def test_the_three_files_report_errors_alike(tmp_path: Path) -> None:
    """Launch file, wall spec and servo map share the loader: a missing file, a TOML error with its
    line, an unknown key with the known ones, each raised as the file's own error type."""
    loaders: list[tuple[Callable[[Path], object], type[ConfigError], str, str, str]] = [
               (load, ConfigError, "config", "[run]\nnme = 'x'\n", "run: unknown key(s) ['nme']"),
               (load_spec, WallSpecError, "wall spec", "[brick]\nmass = 1\n", "brick: unknown key(s) ['mass']"),
               (servo_map.load, servo_map.ServoMapError, "servo map", "modle = 'AX-12A'\n",
                "top level: unknown key(s) ['modle']")]
    for read, error, what, text, unknown in loaders:
        missing = tmp_path / "missing.toml"
        with pytest.raises(error, match=f"cannot read {what} {re.escape(str(missing))}: No such file"):
            read(missing)
        bad = write(tmp_path, "[a]\nb = 1\nc = \n", f"bad-{what}.toml")
        with pytest.raises(error, match=rf"{re.escape(str(bad))}: not valid TOML: .*line 3"):
            read(bad)
        odd = write(tmp_path, text, f"odd-{what}.toml")
        with pytest.raises(error) as info:
            read(odd)
        assert str(info.value).startswith(f"{odd}: {unknown}; known: ["), info.value


@pytest.mark.parametrize("prog, extra", [("mason goal", ["--sequence", "demo"]), ("mason estop", [])])
def test_a_tool_refuses_a_bad_launch_file_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      prog: str, extra: list[str]) -> None:
    from tools import estop, goal
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus]\nno_such_key = 1\n")
    tool = goal if prog == "mason goal" else estop
    assert tool.main(["--config", str(bad), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{prog}: {bad}") and "no_such_key" in err and err.count("\n") == 1, err
