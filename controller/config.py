"""The cell configuration: TOML files in ``config/`` parsed once into frozen dataclasses.

A cell file may ``include = ["robots/x.toml", ...]`` (paths relative to it); included
files contribute top-level tables and may not redefine one. Sections the controller core
does not interpret itself (``devices``, ``planning``, ``robots``, ``calibration``,
``layout``) are kept as raw tables with the file they came from, and each service
validates its own part with ``load_section``.
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from common.errors import ConfigError
from controller.config_loader import load_dataclass, read_toml
from plant.config import OpcuaSection
from states.faults import FaultCause, RecoveryAction
from states.table import CellKind, all_paths, state_tree, working_states

T = TypeVar("T")

RAW_SECTIONS = ("devices", "planning", "robots", "calibration", "layout", "perception_model")


@dataclass(frozen=True)
class CellSection:
    """Which cell this file configures."""

    kind: CellKind
    name: str


@dataclass(frozen=True)
class RunSection:
    """Job handling for a run."""

    max_attempts_per_job: int = field(default=3, metadata={"min": 1, "max": 100})
    hold_s: float = field(default=0.0, metadata={"min": 0.0, "max": 60.0, "unit": "s"})
    # How often the tool cell's carry reads the gripper as the arm moves (0: at the end).
    grip_watch_period_s: float = field(default=0.02, metadata={"min": 0.0, "max": 1.0, "unit": "s"})
    # The tool cell looks for the next tool while the arm carries this one (from over the
    # bin, out of the camera's view of the bed): Perceive then costs nothing on the way.
    perceive_while_carrying: bool = False
    # The jaws open to the grasp's width while the arm approaches the tool, not after it
    # has arrived (the descent into the heap still begins only with them open).
    open_while_approaching: bool = False
    # The tool cell picks a tool the detector scored under this only when no tool scored
    # at or over it has a clear grasp (0: score only breaks ties). In a heap a low score
    # is an unsure class: the look after its neighbours have gone sees it more clearly.
    sure_score: float = field(default=0.0, metadata={"min": 0.0, "max": 1.0})
    # The tool cell weighs each release with the arm's joint torques (``planning.payload``:
    # the change over the bin as the jaws let go). More than the tool's class weighs by
    # over load_tolerance_kg + load_tolerance_fraction of it went into the bin with it,
    # and the next look books what no look named (a failed job saying which bin).
    load_check: bool = False
    load_tolerance_kg: float = field(default=0.2, metadata={"min": 0.0, "max": 10.0, "unit": "kg"})
    load_tolerance_fraction: float = field(default=0.1, metadata={"min": 0.0, "max": 1.0})
    # With load_check, each lifted tool is weighed too, against the empty arm SelfCheck
    # learns (it reads it at rest over the bed): a tool within load_redirect_tolerance_kg
    # of another class's weight, and over twice that from its label's, goes to that
    # class's bin and its job is relabelled (a detector's class flip).
    load_weigh_lift: bool = True
    load_redirect_tolerance_kg: float = field(
        default=0.04, metadata={"min": 0.0, "max": 1.0, "unit": "kg"}
    )
    # A lifted tool heavier than its label by over load_rider_min_kg, and not weighing
    # as another class, has something riding on it (a neighbour gripped too or hooked
    # on): it is set back down where it was picked and tried again, not carried.
    load_rider_min_kg: float = field(default=0.15, metadata={"min": 0.0, "max": 10.0, "unit": "kg"})
    # Every command's default run directory (``controller.cliutil``): run, status, estop,
    # jobs, tail, selfcheck, plan logs, calibrate.
    run_dir: Path = Path("runs/default")


@dataclass(frozen=True)
class LoggingSection:
    """JSON-lines log files with size-based rotation."""

    # Relative to the run directory (an absolute path stays as it is): the logs of a run
    # are RUN_DIR/logs, where ``tail`` and ``report RUN_DIR`` read them.
    dir: Path = Path("logs")
    file_name: str = "cellctl.jsonl"
    max_bytes: int = field(default=5_000_000, metadata={"min": 1_000, "unit": "bytes"})
    backups: int = field(default=5, metadata={"min": 1, "max": 100})
    level: Literal["debug", "info", "warning", "error"] = "info"


@dataclass(frozen=True)
class RecoverySection:
    """Fault cause → recovery action, and what happens when a job's budget is spent."""

    policy: Mapping[FaultCause, RecoveryAction]
    on_budget_spent: Literal["skip_job", "fail_job"] = "skip_job"

    def __post_init__(self) -> None:
        missing = [c.value for c in FaultCause if c not in self.policy]
        if missing:
            raise ValueError(
                "policy must give an action for every fault cause; missing: " + ", ".join(missing)
            )


@dataclass(frozen=True)
class PerceptionSection:
    """Where targets come from, and which runtime runs the model."""

    source: Literal["ground_truth", "model", "fake"] = "fake"
    weights: Path | None = None
    min_score: float = field(default=0.5, metadata={"min": 0.0, "max": 1.0})
    frames: int = field(default=1, metadata={"min": 1, "max": 30})
    # The detector's CPU threads (torch's, and ONNX Runtime's intra-op ones): the cell's
    # computer shares its cores with the simulated hardware in emulation, and a
    # benchmark running N cells at once gives each its share (``bench cell --workers``).
    threads: int = field(default=2, metadata={"min": 1, "max": 64})
    # The model looks at the mirrored frame too, and each place's box and class scores are
    # the mean of the two looks (perception.infer.predict_boxes): twice the network time.
    flip_tta: bool = False
    # "onnx": the same Detector with the network in ONNX Runtime (perception.onnxrt).
    runtime: Literal["torch", "onnx"] = "torch"
    # runtime "onnx" only: a `cellctl export --format onnx` file; unset, the weights are
    # exported into RUN_DIR/onnx/ on first use (and again whenever they change).
    onnx: Path | None = None

    def __post_init__(self) -> None:
        if self.onnx is not None and self.runtime != "onnx":
            raise ValueError(
                f'onnx = {str(self.onnx)!r} is only read with runtime = "onnx" '
                f"(runtime is {self.runtime!r})"
            )


@dataclass(frozen=True)
class SimSection:
    """Simulated hardware: in-process fakes now, emulators when the sim lands."""

    backend: Literal["fakes", "emulated"] = "fakes"
    seed: int = 1
    n_objects: int = field(default=10, metadata={"min": 0, "max": 200})
    scenario: Literal["A", "B"] = "A"
    motion_time_s: float = field(default=0.02, metadata={"min": 0.0, "max": 10.0, "unit": "s"})
    fault_rate: float = field(default=0.0, metadata={"min": 0.0, "max": 1.0})
    # Emulated log cell only: the cutter runs this many times the plan's feed (a pocket
    # at 400-500 mm/min takes 10+ minutes); the plans keep the real feed.
    milling_feed_scale: float = field(default=1.0, metadata={"min": 1.0, "max": 1000.0})


@dataclass(frozen=True)
class RawSection:
    """A table the core passes on to a service, with the file it came from."""

    file: str
    data: Mapping[str, Any]


@dataclass(frozen=True)
class CellConfig:
    """Everything one run needs, validated."""

    source_file: str
    cell: CellSection
    run: RunSection
    logging: LoggingSection
    timeouts_s: Mapping[str, float]
    recovery: RecoverySection
    perception: PerceptionSection
    sim: SimSection
    raw: Mapping[str, RawSection]
    # The plant's OPC UA server (off unless enabled); paths resolved against its file.
    opcua: OpcuaSection = field(default_factory=OpcuaSection)

    def timeout_for(self, state_path: str) -> float:
        """Timeout of a state (its own entry, else its parent's, else ``default``)."""
        parts = state_path.split("_")
        for i in range(len(parts), 0, -1):
            key = "_".join(parts[:i])
            if key in self.timeouts_s:
                return self.timeouts_s[key]
        return self.timeouts_s["default"]

    def section(self, name: str) -> RawSection | None:
        """A raw section for a service, or ``None`` if the file has none."""
        return self.raw.get(name)


KNOWN = (
    "cell",
    "run",
    "logging",
    "timeouts_s",
    "recovery",
    "perception",
    "sim",
    "opcua",
    "include",
)


def _merge_includes(path: Path) -> tuple[dict[str, Any], dict[str, str]]:
    data = read_toml(path)
    origin = dict.fromkeys(data, str(path))
    includes = data.pop("include", [])
    origin.pop("include", None)
    if not isinstance(includes, list) or not all(
        isinstance(i, str) and i and "\x00" not in i for i in includes
    ):
        raise ConfigError(str(path), "include", "expected a list of file paths (no NUL bytes)")
    for inc in includes:
        inc_path = path.parent / inc
        if not inc_path.is_file():  # a config copied elsewhere without what it includes
            raise ConfigError(
                str(path), "include", f"{inc!r} not found (included files are relative to "
                f"this file: looked for {inc_path})",
            )  # fmt: skip
        inc_data = read_toml(inc_path)
        for k, v in inc_data.items():
            if k == "include":
                raise ConfigError(str(inc_path), "include", "included files may not include")
            if k in data:
                raise ConfigError(str(inc_path), k, f"table already defined in {origin[k]}")
            data[k] = v
            origin[k] = str(inc_path)
    return data, origin


def _section(cls: type[T], data: Mapping[str, Any], origin: Mapping[str, str], key: str) -> T:
    table = data.get(key, {})
    file = origin.get(key, origin.get("cell", ""))
    if not isinstance(table, dict):
        raise ConfigError(file, key, "expected a table")
    return load_dataclass(cls, table, file, key)


def load_config(path: Path) -> CellConfig:
    """Parse and validate a cell config file and its includes."""
    data, origin = _merge_includes(path)
    main = str(path)
    for k in data:
        if k not in KNOWN and k not in RAW_SECTIONS:
            allowed = ", ".join(sorted((*KNOWN, *RAW_SECTIONS)))
            raise ConfigError(origin[k], k, f"unknown section (allowed: {allowed})")
    if "cell" not in data:
        raise ConfigError(main, "cell", "missing table [cell] with kind and name")
    cell = _section(CellSection, data, origin, "cell")
    timeouts_raw = data.get("timeouts_s")
    tfile = origin.get("timeouts_s", main)
    if not isinstance(timeouts_raw, dict):
        raise ConfigError(tfile, "timeouts_s", "missing table of state timeouts in seconds")
    valid = set(working_states(cell.kind)) | {"default", "Grasp", "Work", "Recover"}
    valid |= {p.rsplit("_", 1)[0] for p in working_states(cell.kind) if "_" in p}
    timeouts: dict[str, float] = {}
    for k, v in timeouts_raw.items():
        if k not in valid:
            raise ConfigError(tfile, f"timeouts_s.{k}", f"unknown state for a {cell.kind} cell")
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v <= 3600:
            raise ConfigError(tfile, f"timeouts_s.{k}", f"expected seconds in (0, 3600], got {v!r}")
        timeouts[k] = float(v)
    if "default" not in timeouts:
        raise ConfigError(tfile, "timeouts_s.default", "missing key, expected seconds")
    if "recovery" not in data:
        raise ConfigError(main, "recovery", "missing table [recovery] with the fault policy")
    raw: dict[str, RawSection] = {}
    for name in RAW_SECTIONS:
        if name in data:
            if not isinstance(data[name], dict):
                raise ConfigError(origin[name], name, "expected a table")
            raw[name] = RawSection(origin[name], types.MappingProxyType(data[name]))
    return CellConfig(
        source_file=main,
        cell=cell,
        run=_section(RunSection, data, origin, "run"),
        logging=_section(LoggingSection, data, origin, "logging"),
        timeouts_s=types.MappingProxyType(timeouts),
        recovery=_section(RecoverySection, data, origin, "recovery"),
        perception=_section(PerceptionSection, data, origin, "perception"),
        sim=_section(SimSection, data, origin, "sim"),
        raw=types.MappingProxyType(raw),
        opcua=_opcua(cell.kind, data, origin),
    )


def _opcua(kind: CellKind, data: Mapping[str, Any], origin: Mapping[str, str]) -> OpcuaSection:
    """``[opcua]``: every PackML table key a state (or parent) of this cell, every path
    relative to the file that holds the section."""
    sec = _section(OpcuaSection, data, origin, "opcua")
    file = origin.get("opcua", origin.get("cell", ""))
    states = set(all_paths(state_tree(kind)))
    for key in sec.packml_states:
        if key not in states:
            raise ConfigError(
                file, f"opcua.packml_states.{key}", f"unknown state for a {kind} cell"
            )
    return sec.resolve(Path(file).parent if file else Path())


def load_section(cfg: CellConfig, name: str, cls: type[T], sub: str | None = None) -> T | None:
    """Validate one raw section (or sub-table ``name.sub``) into ``cls``; None if absent."""
    sec = cfg.section(name)
    if sec is None:
        return None
    table: Any = sec.data
    key = name
    if sub is not None:
        if sub not in table:
            return None
        table = table[sub]
        key = f"{name}.{sub}"
        if not isinstance(table, dict):
            raise ConfigError(sec.file, key, "expected a table")
    return load_dataclass(cls, table, sec.file, key)
