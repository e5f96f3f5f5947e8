"""Property-based fuzzing of the config loader: the shipped cell configs with one value
replaced, removed or added anywhere, loaded and wired as far as nothing connects. Every
input gives a config or a ``ConfigError`` naming its file; nothing else escapes. Bounded
in ``make test``; ``--hypothesis-profile=long`` runs 100,000 inputs."""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO
from hypothesis import given
from hypothesis import strategies as st

from cells.devices import CellDevices
from common.errors import ConfigError
from controller.config import load_config
from controller.wiring import (
    T_base_cam_from,
    _bin_tops,
    device_entries,
    policy,
    robots_table,
    tool_planner_config,
)

CONFIGS = ("tool_sorting.toml", "log_milling.toml")
scalars = st.one_of(
    st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(), st.text(max_size=12),
    st.sampled_from(["model", "fakes", "aubo", "realsense", "tools", "A", "/dev/null", ""]),
)  # fmt: skip
values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=6) | st.dictionaries(
        st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=10), inner, max_size=3),
    max_leaves=8,
)  # fmt: skip


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string for these characters
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def to_toml(data: dict[str, Any]) -> str:
    """A document TOML reads back as ``data`` (every table written inline)."""
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in data.items())


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


@st.composite
def mutated_config(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    """One shipped config with a value replaced, a key removed or an unknown key added."""
    name = draw(st.sampled_from(CONFIGS))
    data = tomllib.loads((REPO / "config" / name).read_text())
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(list(_paths(data))[1:]))
        parent: Any = data
        for step in path[:-1]:
            parent = parent[step]
        op = draw(st.integers(0, 2))
        if op == 0:
            parent[path[-1]] = draw(values)
        elif op == 1 and isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text("abcdefghij_", min_size=1, max_size=8))] = draw(values)
    return name, data


@pytest.fixture(scope="module")
def config_dir() -> Iterator[Path]:
    """A copy of config/ (the includes resolve beside the file under test)."""
    d = Path(tempfile.mkdtemp(prefix="cfgfuzz-"))
    shutil.copytree(REPO / "config", d / "config")
    yield d / "config"
    shutil.rmtree(d, ignore_errors=True)


def _load_and_wire(path: Path) -> None:
    cfg = load_config(path)
    policy(cfg)
    entries = device_entries(cfg)
    CellDevices(entries, robots_table(cfg))
    if cfg.cell.kind == "tools":
        T_base_cam_from(cfg)
        tool_planner_config(cfg, entries, _bin_tops(cfg))


@given(mutated_config())
def test_any_config_loads_or_names_its_error(
    config_dir: Path, case: tuple[str, dict[str, Any]]
) -> None:
    """A mutated config loads and wires, or raises ``ConfigError`` naming a file of it."""
    name, data = case
    path = config_dir / f"fuzz-{name}"
    path.write_text(to_toml(data))
    try:
        _load_and_wire(path)
    except ConfigError as exc:
        where = exc.file
    else:
        where = str(path)
    assert Path(where).is_relative_to(config_dir), where


def test_the_emitter_round_trips_the_shipped_configs(config_dir: Path) -> None:
    """The fuzzer's TOML writer is faithful: the shipped configs load and wire through it."""
    for name in CONFIGS:
        data = tomllib.loads((REPO / "config" / name).read_text())
        assert tomllib.loads(to_toml(data)) == data
        path = config_dir / f"fuzz-{name}"
        path.write_text(to_toml(data))
        _load_and_wire(path)
