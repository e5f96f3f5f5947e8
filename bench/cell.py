"""``cellctl bench cell``: the whole cell in simulation, trial by trial, scored by the world.

Each scene is one ``cellctl run`` of the emulated cell (real drivers on the emulators, the
shipped models, planning, recovery) in its own process and run directory, on a freshly
generated scene (``seed``, ``seed + 1``, ...). The verdict does not come from the
controller's own bookkeeping but from the simulated world at the end:

- tools (paper 001's criterion): a trial is one tool on the bed; it succeeds when the
  tool lies in its own class's bin at the end and its job was booked done, which the
  controller only does after the 20 cm lift, the ``hold_s`` = 5 s hold without slip and
  the release over the bin. Failures are put in paper 001's classes from what happened
  to the tool: never found or put in the wrong bin → perception interference; its job's
  last fault ``coordinate_drift`` → coordinate drift; it slipped out of the gripper (the
  world's hold events) or ``slip`` → dynamic slippage; anything else → other.
- logs (paper 000): a log's grasp is stable when the log was presented to the cutter
  and no slip or drift was raised while it was worked; task-relevant success when its
  job is done with every joint milled within tolerance and no collision fault. Joint-fit
  error is the milling error of each joint; preparation time is the time spent in
  Perceive, Plan, Approach and Grasp against the job's whole time.

``--faults RATE`` injects faults at RATE per minute of cell time (a Poisson process,
from the end of SelfCheck; kinds drawn by ``FAULT_WEIGHTS``):
camera frames dropped, the gripper's Modbus slaves silent for 2 s, the held object slipping
during transfer, bursts of lost RSI datagrams (log cell), and the controller killed with
SIGKILL and restarted on the same run directory (the job store and the sim host's kept
world state carry over). Every injected fault is appended to ``faults.jsonl`` before it
happens, so a kill is counted too. Lost jobs (a tool moved with no done job, a job left
open) and duplicated jobs (two done jobs for one tool) are counted from the world.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import structlog

from bench.score import (
    aggregate,
    format_cell_bench,
    hold_peaks,
    job_ledger,
    log_ledger,
    per_log,
    read_log_lines,
    score_log_jobs,
    score_tool_scene,
)
from common.progress import progress_bar, write_above
from controller.rundir import RunDirLock

log = structlog.get_logger()

TOOLS_PER_SCENE = {"A": 5, "B": 6}
LOGS_PER_SCENE = 3
SCENE_TIMEOUT_S = 1500.0
MAX_RESTARTS = 50
TOOL_FAULTS = ("camera_drop", "gripper_mute", "slip", "controller_kill")
LOG_FAULTS = ("camera_drop", "gripper_mute", "rsi_burst", "controller_kill")
# How often each kind is drawn: a kill costs a restart (~10 s), so it comes less often.
FAULT_WEIGHTS = {"camera_drop": 3.0, "gripper_mute": 3.0, "slip": 2.5, "rsi_burst": 3.0,
                 "controller_kill": 1.5}  # fmt: skip


@dataclass(frozen=True)
class SceneSpec:
    """One scene of a benchmark: what the child process runs."""

    cell: str
    config: str
    run_dir: str
    seed: int
    scenario: str
    n_objects: int
    hold_s: float
    source: str
    faults_per_min: float
    fault_seed: int
    fault_kinds: tuple[str, ...] = ()  # empty: every kind of the cell
    max_kills: int = 0  # controller kills per scene at most (0: no limit)
    # The cell's detector threads: this machine's cores shared among the scenes run side
    # by side (``--workers``), so no cell's detector crowds out another's simulated arm.
    detector_threads: int = 2


# ----------------------------------------------------------------------------- the child


def scene_config(spec: SceneSpec) -> Any:
    """The cell config of ``spec.config`` with the scene's overrides."""
    from controller.config import load_config

    cfg = load_config(Path(spec.config))
    run_dir = Path(spec.run_dir)
    return replace(
        cfg,
        run=replace(cfg.run, hold_s=spec.hold_s, run_dir=run_dir),
        logging=replace(cfg.logging, dir=Path("logs")),  # RUN_DIR/logs, as every run
        perception=replace(
            cfg.perception,
            source=spec.source,  # type: ignore[arg-type]
            threads=spec.detector_threads,
        ),
        sim=replace(
            cfg.sim,
            backend="emulated",
            seed=spec.seed,
            scenario=spec.scenario,  # type: ignore[arg-type]
            n_objects=spec.n_objects,
        ),
    )


def _append_jsonl(path: Path, row: Mapping[str, Any]) -> None:
    with path.open("a", encoding="utf-8") as f:
        f.write(json.dumps(dict(row)) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(dict(data), indent=1, default=str))
    os.replace(tmp, path)


class FaultInjector:
    """Injects the cell's faults at a Poisson rate while a scene runs (child process)."""

    def __init__(self, spec: SceneSpec, host: Any, machine_state: Any) -> None:
        self._spec = spec
        self._host = host
        self._state = machine_state
        self._kinds = spec.fault_kinds or (TOOL_FAULTS if spec.cell == "tools" else LOG_FAULTS)
        self._log = Path(spec.run_dir) / "faults.jsonl"
        self._kills = _count_kills(self._log)
        self._rng = random.Random(spec.fault_seed * 1009 + _count_lines(self._log))
        self._stop = threading.Event()
        self._slip_pending = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-injector", daemon=True)

    def start(self) -> None:
        if self._spec.faults_per_min > 0:
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _record(self, kind: str, applied: bool, **detail: Any) -> None:
        _append_jsonl(
            self._log,
            {"ts": time.time(), "kind": kind, "applied": applied, "state": self._state(), **detail},
        )

    def _run(self) -> None:
        rate_s = self._spec.faults_per_min / 60.0
        weights = [FAULT_WEIGHTS.get(k, 1.0) for k in self._kinds]
        # Let the cell start first (Init, SelfCheck): faults there only stop the run.
        while str(self._state()) in ("Init", "SelfCheck"):
            if self._stop.wait(0.2):
                return
        while not self._stop.wait(self._rng.expovariate(rate_s)):
            kind = self._rng.choices(self._kinds, weights)[0]
            try:
                self._inject(kind)
            except Exception as exc:  # the host may be going down with the run
                log.warning("fault_injection_failed", kind=kind, error=str(exc))

    def _slip_at_transfer(self) -> None:
        """Wait (60 s at most) for a transfer, then let the held tool slip."""
        try:
            deadline = time.monotonic() + 60.0
            while not str(self._state()).startswith("Work_Transfer"):
                if self._stop.wait(0.05) or time.monotonic() > deadline:
                    return
            time.sleep(self._rng.uniform(0.2, 1.0))
            if bool(self._host.request("inject", "slip", "aubo")):
                self._record("slip", True)
        except Exception as exc:  # the host may be going down with the run
            log.warning("fault_injection_failed", kind="slip", error=str(exc))
        finally:
            self._slip_pending.clear()

    def _inject(self, kind: str) -> None:
        state = str(self._state())
        if state in ("Done", "Failed", "Init", "SelfCheck", "EStop"):
            return
        if kind == "controller_kill":
            if 0 < self._spec.max_kills <= self._kills:
                return
            self._record(kind, True)
            os.kill(os.getpid(), signal.SIGKILL)
        elif kind == "slip":  # at the next transfer, without holding the other kinds up
            if not self._slip_pending.is_set():
                self._slip_pending.set()
                threading.Thread(target=self._slip_at_transfer, daemon=True).start()
        elif kind == "camera_drop":
            if self._host.request("inject", "camera_drop", 1):
                self._record(kind, True, frames=1)
        elif kind == "gripper_mute":
            if self._host.request("inject", "gripper_mute", 2.0):
                self._record(kind, True, seconds=2.0)
        elif kind == "rsi_burst":
            device = self._rng.choice(("kuka_handling", "kuka_milling"))
            if self._host.request("inject", "rsi_burst", device, 25):
                self._record(kind, True, device=device, datagrams=25)


def _count_kills(path: Path) -> int:
    if not path.exists():
        return 0
    return sum('"controller_kill"' in line for line in path.read_text().splitlines())


def _count_lines(path: Path) -> int:
    if not path.exists():
        return 0
    with path.open(encoding="utf-8") as f:
        return sum(1 for _ in f)


def run_scene(spec: SceneSpec) -> int:
    """Run one scene to its end in this process; writes ``scene.json`` in the run dir."""
    from functools import partial

    from controller.runner import RunOptions, run_cell
    from controller.simwiring import build_emulated_services, sim_tool_layout

    cfg = scene_config(spec)
    run_dir = Path(spec.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    initial_file = run_dir / "initial.json"
    final: dict[str, Any] = {}
    holder: dict[str, Any] = {}

    def machine_state() -> str:
        m = holder.get("machine")
        return "Init" if m is None else str(m.state)

    def on_host(host: Any) -> None:
        holder["host"] = host
        if not initial_file.exists():  # the first start, not a restart after a kill
            _write_json(initial_file, host.request("world_state"))

    def on_machine(machine: Any, _wiring: Any) -> None:
        holder["machine"] = machine
        injector = FaultInjector(spec, holder["host"], machine_state)
        holder["injector"] = injector
        injector.start()

    t0 = time.time()
    try:
        summary = run_cell(
            cfg,
            RunOptions(run_dir, sim=True, max_jobs=None, log_dir=run_dir / "logs"),
            wiring_factory=partial(build_emulated_services, final_state=final, on_host=on_host),
            on_machine=on_machine,
        )
    finally:
        inj = holder.get("injector")
        if inj is not None:
            inj.stop()
    bins = (
        {b.class_name: {"pose": asdict(b.pose), "size_m": list(b.size_m)}
         for b in sim_tool_layout(cfg).bins}
        if spec.cell == "tools"
        else {}
    )  # fmt: skip
    _write_json(
        run_dir / "scene.json",
        {
            "spec": asdict(spec),
            "summary": summary.as_dict(),
            "final": final,
            "bins": bins,
            "wall_s": time.time() - t0,
        },
    )
    return 0


# ----------------------------------------------------------------------------- parent


def scene_spec(args: argparse.Namespace, out: Path, k: int) -> SceneSpec:
    """The ``k``-th scene of a benchmark (seed ``args.seed + k``)."""
    cell = args.cell
    per = args.per_scene or (TOOLS_PER_SCENE[args.scenario] if cell == "tools" else LOGS_PER_SCENE)
    config = args.config or (
        "config/tool_sorting.toml" if cell == "tools" else "config/log_milling.toml"
    )
    return SceneSpec(
        cell=cell,
        config=str(Path(config).resolve()),
        run_dir=str((out / f"scene-{args.seed + k:05d}").resolve()),
        seed=args.seed + k,
        scenario=args.scenario if cell == "tools" else "A",
        n_objects=per,
        hold_s=args.hold_s,
        source=args.source,
        faults_per_min=args.faults,
        fault_seed=args.seed + k,
        fault_kinds=tuple(k for k in (args.fault_kinds or "").split(",") if k),
        max_kills=int(args.max_kills),
        detector_threads=detector_threads(int(getattr(args, "workers", 1))),
    )


def detector_threads(workers: int) -> int:
    """Each of ``workers`` cells' share of this machine's cores, one at least."""
    return max(1, (os.cpu_count() or 1) // max(workers, 1))


def _job_rows(run_dir: Path) -> tuple[list[dict[str, Any]], dict[int, Counter[str]]]:
    from controller.jobs import JobStore

    with JobStore(run_dir) as store:
        jobs = [j.as_dict() for j in store.all()]
        faults = {
            int(j["id"]): Counter(c.value for c in store.fault_causes(int(j["id"]))) for j in jobs
        }
    return jobs, faults


def _run_child(spec: SceneSpec, timeout_s: float) -> dict[str, Any]:
    """Run one scene's child, restarting it after each injected kill."""
    run_dir = Path(spec.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "spec.json").write_text(json.dumps(asdict(spec)))
    restarts = 0
    t0 = time.monotonic()
    rc: int | None = None
    err = ""
    while True:
        left = timeout_s - (time.monotonic() - t0)
        with (run_dir / "child.log").open("ab") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "bench.cell", "--scene", str(run_dir)],
                stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
            try:
                rc = proc.wait(max(left, 1.0))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                rc, err = None, f"scene did not finish in {timeout_s:.0f} s"
                break
        with contextlib.suppress(ProcessLookupError):  # the sim host and any helper
            os.killpg(proc.pid, signal.SIGKILL)
        if rc == -signal.SIGKILL and restarts < MAX_RESTARTS:
            restarts += 1
            continue
        if rc != 0:
            err = f"scene process ended with {rc} (see {run_dir / 'child.log'})"
        break
    return {"rc": rc, "restarts": restarts, "error": err, "wall_s": time.monotonic() - t0}


def _score_scene(
    spec: SceneSpec, child: Mapping[str, Any], tolerance_mm: float = 0.5
) -> dict[str, Any]:
    run_dir = Path(spec.run_dir)
    res: dict[str, Any] = {"seed": spec.seed, **child}
    faults = (
        [json.loads(x) for x in (run_dir / "faults.jsonl").read_text().splitlines() if x]
        if (run_dir / "faults.jsonl").exists()
        else []
    )
    res["injected"] = dict(Counter(f["kind"] for f in faults if f.get("applied")))
    scene_file = run_dir / "scene.json"
    if not scene_file.exists():
        res["error"] = res["error"] or "no scene.json"
        return res
    scene = json.loads(scene_file.read_text())
    jobs, fault_counts = _job_rows(run_dir)
    res["summary"] = {k: scene["summary"][k] for k in ("done", "skipped", "failed", "faults")}
    res["visits"] = scene["summary"].get("visits", {})
    if spec.cell == "tools":
        initial = json.loads((run_dir / "initial.json").read_text())
        rows = score_tool_scene(initial, scene["final"], scene["bins"], jobs, fault_counts)
        from bench.timing import job_timings, move_pacing, trial_timing

        lines = read_log_lines(run_dir / "logs")
        timings = job_timings(lines)
        res["pacing"] = move_pacing(lines)
        for row in rows:
            row.update(trial_timing(row["job_ids"], timings))
        res["trials"] = rows
        res["ledger"] = job_ledger(rows, jobs, scene["final"].get("hold_events"))
        res["holds"] = hold_peaks(scene["final"].get("hold_events"))
    else:
        lines = read_log_lines(run_dir / "logs")
        initial = json.loads((run_dir / "initial.json").read_text())
        res["trials"] = per_log(score_log_jobs(lines, jobs, tolerance_mm), len(initial["labels"]))
        res["ledger"] = log_ledger(lines, jobs)
    return res


def bench_cell(args: argparse.Namespace) -> dict[str, Any]:
    """Run every scene (``args.workers`` at a time), score them, aggregate."""

    out = Path(args.out or f"runs/bench/{args.cell}-{args.scenario}-{args.seed}")
    with RunDirLock(out, "cellctl bench cell"):
        return _bench_cell_locked(args, out)


def _bench_cell_locked(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    def one(spec: SceneSpec) -> dict[str, Any]:
        if args.rescore:
            # A scene's own controller may outlive a killed benchmark: rescoring stops
            # at a scene that is still running rather than score it under its feet (a
            # scene not run yet is run below, by a child that takes the lock itself).
            RunDirLock(Path(spec.run_dir), "cellctl bench cell --rescore").acquire().release()
        scored_file = Path(spec.run_dir) / "scored.json"
        scene_file = Path(spec.run_dir) / "scene.json"
        if args.rescore and not scored_file.exists() and scene_file.exists():
            # the scene ran to its end but its benchmark process was stopped first
            kills = _count_kills(Path(spec.run_dir) / "faults.jsonl")
            child = {"rc": 0, "restarts": kills, "error": "",
                     "wall_s": json.loads(scene_file.read_text()).get("wall_s", 0.0)}  # fmt: skip
            res = _score_scene(spec, child, args.tolerance_mm)
            _write_json(scored_file, res)
            return res
        if scored_file.exists() and not args.rerun:  # an interrupted benchmark goes on
            old = dict(json.loads(scored_file.read_text()))
            if not args.rescore:
                return old
            child = {k: old[k] for k in ("rc", "restarts", "error", "wall_s") if k in old}
            res = _score_scene(spec, child, args.tolerance_mm)
            _write_json(scored_file, res)
            return res
        child = _run_child(spec, args.scene_timeout_s)
        try:
            res = _score_scene(spec, child, args.tolerance_mm)
        except (OSError, ValueError, KeyError) as exc:
            res = {"seed": spec.seed, **child, "error": f"scoring failed: {exc}"}
        _write_json(scored_file, res)
        if not args.json:
            n_ok = sum(
                bool(t.get("success", t.get("task_relevant"))) for t in res.get("trials", [])
            )
            write_above(
                f"  scene seed {spec.seed}: {n_ok}/{len(res.get('trials', []))} ok, "
                f"{res['wall_s']:.0f} s, injected {sum(res.get('injected', {}).values())}"
                + (f", {res['error']}" if res.get("error") else ""),
                file=sys.stdout,
            )
        return res

    # Scenes until the trials are there: a generated scene may hold fewer objects than
    # asked (the isolated scenario rejects crowded placements), so the count is kept.
    wanted = args.trials if args.cell == "tools" else args.logs
    workers = max(int(args.workers), 1)
    scenes: list[dict[str, Any]] = []
    k = 0
    show = not (args.json or getattr(args, "no_progress", False))
    unit = "tools" if args.cell == "tools" else "logs"
    bar = progress_bar(wanted, f"bench cell {args.cell}", unit, enabled=show)
    with bar, ThreadPoolExecutor(max_workers=workers) as pool:
        running: dict[Any, int] = {}
        while True:
            have = sum(len(s.get("trials", [])) for s in scenes)
            in_flight = len(running) * int(scene_spec(args, out, 0).n_objects)
            broken = sum(1 for s in scenes if not s.get("trials"))
            while have + in_flight < wanted and len(running) < workers and broken < 5:
                running[pool.submit(one, scene_spec(args, out, k))] = k
                k += 1
                in_flight = len(running) * int(scene_spec(args, out, 0).n_objects)
            if not running:
                break
            done_f, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in done_f:
                running.pop(fut)
                scenes.append(fut.result())
                bar.update(min(len(scenes[-1].get("trials", [])), wanted - bar.n))
    scenes.sort(key=lambda s: int(s["seed"]))
    res = aggregate(args.cell, scenes)
    res["scenario"] = args.scenario if args.cell == "tools" else None
    res["seed"] = args.seed
    res["faults_per_min"] = args.faults
    res["source"] = args.source
    res["detector_threads"] = detector_threads(workers)
    res["out"] = str(out)
    # The command that reproduces the numbers (a --rescore or --rerun only rescored them).
    argv = [a for a in sys.argv[1:] if a not in ("--rescore", "--rerun")]
    res["command"] = " ".join(["cellctl", *argv])
    _write_json(out / "bench.json", res)
    return res


def add_parser(sub: Any) -> None:
    """``bench cell`` under ``cellctl bench``."""
    p = sub.add_parser("cell", help="the whole cell in simulation, scored by the world")
    p.add_argument("--cell", choices=("tools", "logs"), required=True, help="which cell")
    p.add_argument(
        "--scenario", choices=("A", "B"), default="A", help="tools: A isolated, B cluttered"
    )
    p.add_argument("--trials", type=int, default=200, help="tools: tools to pick")
    p.add_argument("--logs", type=int, default=20, help="logs: logs to mill")
    p.add_argument("--seed", type=int, default=1, help="the first scene's seed")
    p.add_argument("--faults", type=float, default=0.0, help="injected faults per minute")
    p.add_argument(
        "--fault-kinds", default="",
        help=f"comma list (default all): tools {','.join(TOOL_FAULTS)}; "
        f"logs {','.join(LOG_FAULTS)}",
    )  # fmt: skip
    p.add_argument("--max-kills", type=int, default=0, help="controller kills per scene (0: any)")
    p.add_argument(
        "--workers", type=int, default=1,
        help="scenes run side by side (a scene's sim host and controller take about two "
        "cores to keep the simulated arm in real time: late servo refills in the summary "
        "say there were too many)",
    )  # fmt: skip
    p.add_argument("--per-scene", type=int, default=0, help="objects per scene (0: default)")
    p.add_argument("--hold-s", type=float, default=5.0, help="the hold test (paper 001: 5 s)")
    p.add_argument(
        "--source", choices=("model", "ground_truth"), default="model",
        help="targets from the shipped model or the simulator's ground truth",
    )  # fmt: skip
    p.add_argument("--config", default=None, help="cell config (default: the cell's)")
    p.add_argument("--out", default=None, help="benchmark folder (default runs/bench/...)")
    p.add_argument(
        "--scene-timeout-s", type=float, default=SCENE_TIMEOUT_S,
        help="a scene running longer is stopped and scored as it stands (s)",
    )  # fmt: skip
    p.add_argument(
        "--tolerance-mm", type=float, default=0.5,
        help="logs: joint-fit tolerance of a task-relevant grasp (paper 000: ±0.5 mm)",
    )  # fmt: skip
    p.add_argument("--rerun", action="store_true", help="run scenes already scored again")
    p.add_argument("--rescore", action="store_true", help="score the scenes run before again")
    p.add_argument("--json", action="store_true", help="last line: the result as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_bench_cell)


def cmd_bench_cell(args: argparse.Namespace) -> int:
    """Run the benchmark and print its numbers."""
    kinds = TOOL_FAULTS if args.cell == "tools" else LOG_FAULTS
    bad = [k for k in (args.fault_kinds or "").split(",") if k and k not in kinds]
    if bad:
        print(f"bench cell: --fault-kinds {','.join(bad)}: not a fault of the {args.cell} "
              f"cell (choose from {', '.join(kinds)})", file=sys.stderr)  # fmt: skip
        return 2
    if args.cell == "logs" and args.workers > 1:
        print("bench cell: the log cell's RSI ports allow one scene at a time (--workers 1)",
              file=sys.stderr)  # fmt: skip
        return 2
    from controller.config import load_config

    # Read once here: a missing or wrong config is one clear error, not a traceback in
    # every scene's child.log (a ConfigError names the file and key; the CLI prints it).
    config = Path(scene_spec(args, Path("."), 0).config)
    cfg = load_config(config)
    if str(cfg.cell.kind) != args.cell:
        print(f"bench cell: {config} configures the {cfg.cell.kind} cell, not --cell "
              f"{args.cell}", file=sys.stderr)  # fmt: skip
        return 2
    res = bench_cell(args)
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "tct_s"}))
    else:
        print(format_cell_bench(res, args.scenario))
    return 0 if not res["scene_errors"] else 1


def _scene_main(run_dir: str) -> int:
    raw = json.loads((Path(run_dir) / "spec.json").read_text())
    raw["fault_kinds"] = tuple(raw.get("fault_kinds", ()))
    spec = SceneSpec(**raw)
    return run_scene(spec)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--scene":
        sys.exit(_scene_main(sys.argv[2]))
    print("usage: python -m bench.cell --scene RUN_DIR", file=sys.stderr)
    sys.exit(2)
