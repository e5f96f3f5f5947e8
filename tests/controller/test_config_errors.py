"""Bad configuration files give exit status 2 and one clear message naming file and key."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from conftest import CELLCTL, ENV, cell_toml

from common.errors import ConfigError
from controller.config import load_config

GOOD = cell_toml()

CASES: list[tuple[str, str, str]] = [
    # (id, file text, text that must appear in the message)
    ("missing_cell", GOOD.replace('[cell]\nkind = "tools"\nname = "test_tools"\n', ""), "cell"),
    ("wrong_kind", GOOD.replace('kind = "tools"', 'kind = "forklift"'), "cell.kind"),
    (
        "wrong_type",
        GOOD.replace("max_attempts_per_job = 3", 'max_attempts_per_job = "three"'),
        "run.max_attempts_per_job",
    ),
    (
        "out_of_range",
        GOOD.replace("max_attempts_per_job = 3", "max_attempts_per_job = 0"),
        "run.max_attempts_per_job",
    ),
    ("unknown_key", GOOD.replace("[run]\n", "[run]\nmax_speed = 3\n"), "run.max_speed"),
    ("no_detector_threads", GOOD + "\n[perception]\nthreads = 0\n", "perception.threads"),
    ("sure_score_over_one", GOOD.replace("[run]\n", "[run]\nsure_score = 1.5\n"), "run.sure_score"),
    ("unknown_section", GOOD + "\n[robot_arm]\nx = 1\n", "robot_arm"),
    ("bad_toml", GOOD.replace("[run]", "[run"), "not valid TOML"),
    ("negative_timeout", GOOD.replace("default = 5.0", "default = -1.0"), "timeouts_s.default"),
    (
        "unknown_state_timeout",
        GOOD.replace("default = 5.0", "default = 5.0\nMill = 3.0"),
        "timeouts_s.Mill",
    ),
    ("missing_policy_cause", GOOD.replace('slip = "retry_perceive"\n', ""), "slip"),
    (
        "bad_policy_action",
        GOOD.replace('slip = "retry_perceive"', 'slip = "pray"'),
        "recovery.policy.slip",
    ),
    ("bad_backend", GOOD.replace('backend = "fakes"', 'backend = "unity"'), "sim.backend"),
    (
        "motion_time_wrong_unit",
        GOOD.replace("motion_time_s = 0.0", "motion_time_s = 500.0"),
        "sim.motion_time_s",
    ),
    ("bad_include", 'include = ["robots/nope.toml"]\n' + GOOD, "nope.toml"),
    # Found by the long property run: a NUL in a path was a ValueError traceback.
    ("nul_include", 'include = ["\\u0000"]\n' + GOOD, "include"),
    ("missing_timeouts", GOOD.replace("[timeouts_s]\ndefault = 5.0\n", ""), "timeouts_s"),
]


@pytest.mark.parametrize(("case", "text", "needle"), CASES, ids=[c[0] for c in CASES])
def test_bad_config_exits_2_with_file_and_key(
    tmp_path: Path, case: str, text: str, needle: str
) -> None:
    """``cellctl run`` on a bad file exits 2 naming the file and key, with no traceback."""
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    proc = subprocess.run(
        [CELLCTL, "run", "--sim", "--config", str(cfg), "--run-dir", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=60,
        env=ENV,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert needle in proc.stderr
    assert "config error" in proc.stderr
    assert str(cfg) in proc.stderr or "nope.toml" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) <= 3
    # Nothing was created: a bad config touches no job store.
    assert not (tmp_path / "run" / "jobs.sqlite").exists()


def test_unreadable_file_is_a_config_error(tmp_path: Path) -> None:
    """A missing file raises ConfigError naming it."""
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "absent.toml")


def test_include_cannot_redefine_a_table(tmp_path: Path) -> None:
    """An included file that redefines a table of the main file is refused, naming both."""
    (tmp_path / "inc.toml").write_text("[run]\nhold_s = 1.0\n")
    main = tmp_path / "main.toml"
    main.write_text('include = ["inc.toml"]\n' + GOOD)
    with pytest.raises(ConfigError, match=r"inc\.toml: run: table already defined"):
        load_config(main)


def test_shipped_configs_load() -> None:
    """Both shipped cell configs parse, with their includes."""
    repo = Path(__file__).resolve().parents[2]
    tools = load_config(repo / "config/tool_sorting.toml")
    logs = load_config(repo / "config/log_milling.toml")
    assert tools.cell.kind == "tools"
    assert logs.cell.kind == "logs"
    assert tools.section("calibration") is not None
    assert logs.timeout_for("Work_Mill_Cut") == 300.0
    assert logs.timeout_for("Work_Mill_Present") == 60.0


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ("margin_m = 0.5", "planning.heap.margin_m"),
        ('min_points = "3"', "planning.heap.min_points"),
        ("min_points = 2.5", "planning.heap.min_points"),
        ("clearance = 0.01", "planning.heap.clearance"),
    ],
)
def test_a_bad_heap_setting_is_a_config_error_naming_the_key(
    tmp_path: Path, table: str, needle: str
) -> None:
    """``[planning.heap]``: an unknown key, a wrong type or a value out of range is a
    ConfigError naming ``planning.heap.<key>``; good values reach the planner's fields."""
    from controller.wiring import heap_settings

    cfg = tmp_path / "heap.toml"
    cfg.write_text(GOOD + f"\n[planning.heap]\n{table}\n")
    with pytest.raises(ConfigError, match=needle):
        heap_settings(load_config(cfg))
    cfg.write_text(GOOD + "\n[planning.heap]\nmargin_m = 0.008\nmin_points = 5\n")
    assert heap_settings(load_config(cfg)) == {"heap_margin_m": 0.008, "heap_min_points": 5}


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ('pass_pregrasp = "yes"', "planning.motion.pass_pregrasp: .*true or false"),
        ("pass_pregrasp = 1", "planning.motion.pass_pregrasp: .*true or false"),
        ("blend = true", "planning.motion.blend: .*pass_pregrasp, low_approach"),
        ('low_approach = "no"', "planning.motion.low_approach: .*true or false"),
    ],
)
def test_a_bad_motion_setting_is_a_config_error_naming_the_key(
    tmp_path: Path, table: str, needle: str
) -> None:
    """``[planning.motion]``: an unknown key or a value that is not a boolean is a
    ConfigError naming ``planning.motion.<key>``; a good one reaches the planner."""
    from controller.wiring import motion_settings

    cfg = tmp_path / "motion.toml"
    cfg.write_text(GOOD + f"\n[planning.motion]\n{table}\n")
    with pytest.raises(ConfigError, match=needle):
        motion_settings(load_config(cfg))
    cfg.write_text(GOOD + "\n[planning.motion]\npass_pregrasp = false\nlow_approach = false\n")
    assert motion_settings(load_config(cfg)) == {"pass_pregrasp": False, "low_approach": False}
    cfg.write_text(GOOD)
    assert motion_settings(load_config(cfg)) == {}


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ('runtime = "tensorrt"', r"perception\.runtime: expected one of 'torch', 'onnx'"),
        ('onnx = "m.onnx"', r"perception: onnx = 'm\.onnx' is only read with runtime = \"onnx\""),
    ],
)
def test_a_bad_perception_runtime_is_a_config_error_naming_the_key(
    tmp_path: Path, table: str, needle: str
) -> None:
    """An unknown ``perception.runtime``, or an ONNX file given to the torch runtime, is
    refused at load with the file and key."""
    cfg = tmp_path / "cell.toml"
    cfg.write_text(GOOD + f"\n[perception]\n{table}\n")
    with pytest.raises(ConfigError, match=needle) as err:
        load_config(cfg)
    assert err.value.file == str(cfg)
