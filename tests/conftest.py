"""Shared fixtures: cell configs written to a temp dir, and an in-process cell harness."""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
CELLCTL = str(VENV_BIN / "cellctl")

# The repo root first (so tests/drivers never shadows the drivers package), then tests/
# for the shared helpers (cellharness, ctlproc).
sys.path.insert(0, str(REPO))
sys.path.append(str(REPO / "tests"))


# Property-based fuzzing: a few hundred fresh inputs per property in `make test` (new ones
# each run: the examples are drawn afresh, and a failure found once is replayed from
# .hypothesis/), and 100,000 with `pytest --hypothesis-profile=long`.
_FUZZ = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
settings.register_profile("default", max_examples=300, **_FUZZ)  # type: ignore[arg-type]
settings.register_profile("long", max_examples=100_000, **_FUZZ)  # type: ignore[arg-type]


def pytest_configure(config: pytest.Config) -> None:
    """Load the profile named by ``--hypothesis-profile`` (this conftest registers its
    profiles after hypothesis's own plugin has read the option)."""
    settings.load_profile(config.getoption("hypothesis_profile", None) or "default")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under the ``long`` profile a property runs for many minutes: pytest-timeout's
    per-test limit would stop it half-way (and hypothesis would then report the stop as
    a flaky failure), so it is lifted for the property tests."""
    if (config.getoption("hypothesis_profile", None) or "default") != "long":
        return
    for item in items:
        if getattr(getattr(item, "obj", None), "is_hypothesis_test", False):
            item.add_marker(pytest.mark.timeout(0))


def _timeouts(cell: str) -> str:
    return "[timeouts_s]\ndefault = 5.0\n"


POLICY = """
[recovery]
on_budget_spent = "skip_job"

[recovery.policy]
perception_miss = "retry_perceive"
coordinate_drift = "retry_perceive"
slip = "retry_perceive"
collision_risk = "rehome"
ik_unreachable = "skip_job"
driver_fault = "rehome"
timeout = "rehome"
operator_stop = "skip_job"
estop = "halt"
"""


def cell_toml(
    cell: str = "tools",
    n_objects: int = 3,
    motion_time_s: float = 0.0,
    fault_rate: float = 0.0,
    max_attempts: int = 3,
    extra: str = "",
    timeouts: str | None = None,
    policy: str = POLICY,
) -> str:
    """A complete cell config as TOML text."""
    return (
        f'[cell]\nkind = "{cell}"\nname = "test_{cell}"\n\n'
        f"[run]\nmax_attempts_per_job = {max_attempts}\n\n"
        f"{timeouts if timeouts is not None else _timeouts(cell)}\n"
        f"{policy}\n"
        f'[sim]\nbackend = "fakes"\nseed = 3\nn_objects = {n_objects}\n'
        f"motion_time_s = {motion_time_s}\nfault_rate = {fault_rate}\n"
        f"{extra}"
    )


@pytest.fixture
def write_config(tmp_path: Path) -> Callable[..., Path]:
    """Write a cell config into the test's temp dir and return its path."""

    def write(name: str = "cell.toml", **kw: object) -> Path:
        text = kw.pop("text", None)
        p = tmp_path / name
        p.write_text(str(text) if text is not None else cell_toml(**kw))  # type: ignore[arg-type]
        return p

    return write


@pytest.fixture
def sock_dir() -> Path:
    """A short temp dir for a run directory with a control socket; removed afterwards."""
    import shutil
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="cc-", dir="/tmp"))
    yield d  # type: ignore[misc]
    shutil.rmtree(d, ignore_errors=True)


def run_with_deadline(fn: Callable[[], object], timeout_s: float = 60.0) -> object:
    """Run ``fn`` on a thread and fail the test if it does not return in time."""
    box: dict[str, object] = {}

    def target() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # re-raised on the test thread
            box["error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        pytest.fail(f"did not finish within {timeout_s} s")
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box.get("value")


ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}

# ``plan logs`` on a small MOEA/D budget (appended to a log cell config): seconds, not
# minutes, for the tests that run it.
SMALL_BUDGET = """
[planning.log_grasp]
n_candidates = 5

[planning.log_grasp.moead]
n_partitions = 2
n_gen = 3
n_neighbors = 5
seed = 2
"""
