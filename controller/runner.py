"""Wiring one run: config → logging, job store, services, machine, operator socket."""

from __future__ import annotations

import contextlib
import os
import signal
import statistics
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import structlog

from common.errors import CellError
from controller.config import CellConfig
from controller.control import ControlServer
from controller.fakes import (
    SPECS,
    FakeDevices,
    FakeMilling,
    FakePerception,
    FakePlanner,
    FakeWorld,
    FaultInjector,
)
from controller.jobbook import JobBook
from controller.jobs import JobStore
from controller.logs import CONTEXT, configure_logging, shutdown_logging
from controller.machine import CellMachine
from states.registry import build_states
from states.services import RecoveryPolicy, Services

log = structlog.get_logger()


@dataclass(frozen=True)
class RunOptions:
    """What the command line adds to the config."""

    run_dir: Path
    sim: bool
    max_jobs: int | None
    log_dir: Path | None = None


@dataclass
class Wiring:
    """The services of one run and what to release at the end."""

    services: Services
    sources: dict[str, str]
    closers: list[Callable[[], None]] = field(default_factory=list)
    injector: FaultInjector | None = None


def build_fake_services(cfg: CellConfig, run_dir: Path, max_jobs: int | None) -> Wiring:
    """Services over the in-process fakes (``--sim`` until the emulated cell is wired)."""
    cell = cfg.cell.kind
    faults = FaultInjector(cfg.sim.fault_rate, cfg.sim.seed * 7919 + os.getpid())
    world = FakeWorld(run_dir, cell, cfg.sim.n_objects, cfg.sim.seed)
    devices = FakeDevices(cell, world, cfg.sim.motion_time_s, faults)
    spec = SPECS[cell]
    services = Services(
        devices=devices,
        perception=FakePerception(world, devices.cam, faults),
        planner=FakePlanner(cell, faults),
        jobs=_NOT_WIRED,
        policy=_policy(cfg),
        arm_roles=spec.arm_roles,
        gripper_role=spec.gripper_role,
        milling=FakeMilling(faults) if cell == "logs" else None,
        hold_s=cfg.run.hold_s,
        max_jobs=max_jobs,
    )
    return Wiring(
        services,
        {"devices": "in-process fakes", "perception": "fake", "planning": "fake"},
        [devices.close_all],
        faults,
    )


def _policy(cfg: CellConfig) -> RecoveryPolicy:
    return RecoveryPolicy(
        actions=cfg.recovery.policy,
        max_attempts_per_job=cfg.run.max_attempts_per_job,
        on_budget_spent=cfg.recovery.on_budget_spent,
    )


class _NotWired:
    """Stands for the job book until ``run_cell`` plugs the real one in."""

    def __getattr__(self, name: str) -> Any:
        raise CellError("job book used before the run wired it")


_NOT_WIRED: Any = _NotWired()


@dataclass(frozen=True)
class RunSummary:
    """What ``cellctl run`` prints at the end."""

    final_state: str
    done: int
    skipped: int
    failed: int
    pending: int
    closed_this_run: int
    mean_cycle_s: float | None
    median_cycle_s: float | None
    recovered_after_crash: int
    faults: dict[str, int]
    sources: dict[str, str]
    visits: dict[str, int]
    run_dir: str

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dict(self.__dict__)

    def text(self) -> str:
        """Readable summary."""

        def fmt(v: float | None) -> str:
            return "-" if v is None else f"{v:.3f} s"

        src = ", ".join(f"{k}={v}" for k, v in self.sources.items())
        faults = ", ".join(f"{k}={v}" for k, v in sorted(self.faults.items())) or "none"
        return (
            f"run finished in {self.final_state} ({self.run_dir})\n"
            f"  jobs: done {self.done}, skipped {self.skipped}, failed {self.failed}, "
            f"pending {self.pending} (closed by this run: {self.closed_this_run})\n"
            f"  cycle time: mean {fmt(self.mean_cycle_s)}, median {fmt(self.median_cycle_s)}\n"
            f"  faults: {faults}; jobs recovered after a crash: {self.recovered_after_crash}\n"
            f"  sources: {src}"
        )


@contextlib.contextmanager
def _signals(on_signal: Callable[[], None]) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, _frame: object) -> None:
        log.warning("signal_received", signal=signal.Signals(signum).name)
        on_signal()

    for s in old:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_cell(
    cfg: CellConfig,
    opts: RunOptions,
    wiring_factory: Callable[[CellConfig, Path, int | None], Wiring] | None = None,
    on_machine: Callable[[CellMachine, Wiring], None] | None = None,
) -> RunSummary:
    """Run the cell until ``Done`` or ``Failed`` (``EStop`` waits for ``reset``)."""
    run_dir = opts.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    configure_logging(
        opts.log_dir or cfg.logging.dir,
        cfg.logging.file_name,
        cfg.logging.max_bytes,
        cfg.logging.backups,
        cfg.logging.level,
    )
    CONTEXT.update(cell=cfg.cell.name, state="Init", job=None)
    store = JobStore(run_dir).open()
    closers: list[Callable[[], None]] = [store.close, shutdown_logging]
    try:
        recovered = store.recover_after_crash()
        for job in recovered:
            log.warning("job_recovered_after_crash", job_id=job.id, attempts=job.attempts)
        factory = wiring_factory or _default_factory(opts)
        wiring = factory(cfg, run_dir, opts.max_jobs)
        closers[:0] = wiring.closers
        book = JobBook(store, cfg.cell.kind, [j.id for j in recovered])
        services = _with_jobs(wiring.services, book)
        machine = CellMachine(
            cfg.cell.kind, build_states(cfg.cell.kind), services, cfg.timeout_for, store.counts
        )
        server = ControlServer(run_dir, machine.request)
        server.start()
        closers.insert(0, server.stop)
        log.info("run_started", sources=wiring.sources, max_jobs=opts.max_jobs, pid=os.getpid())
        if on_machine is not None:
            on_machine(machine, wiring)

        def interrupt() -> None:
            services.devices.stop_all_now()
            machine.quit()

        with _signals(interrupt):
            final = machine.run(exit_states=("Done", "Failed"))
        left = services.jobs.active()
        if left is not None:
            store.requeue(left.id, "controller stopped")
        counts = store.counts()
        cycles = [j.cycle_time_s for j in store.by_status("done") if j.cycle_time_s is not None]
        summary = RunSummary(
            final_state=final,
            done=counts["done"],
            skipped=counts["skipped"],
            failed=counts["failed"],
            pending=counts["pending"] + counts["active"],
            closed_this_run=book.finished_this_run(),
            mean_cycle_s=statistics.fmean(cycles) if cycles else None,
            median_cycle_s=statistics.median(cycles) if cycles else None,
            recovered_after_crash=len(recovered),
            faults=dict(machine.faults_seen),
            sources=wiring.sources,
            visits=dict(machine.visits),
            run_dir=str(run_dir),
        )
        log.info("run_summary", **summary.as_dict())
        return summary
    finally:
        for close in closers:
            with contextlib.suppress(Exception):
                close()
        time.sleep(0)


def _with_jobs(services: Services, book: JobBook) -> Services:
    from dataclasses import replace

    return replace(services, jobs=book)


def _default_factory(opts: RunOptions) -> Callable[[CellConfig, Path, int | None], Wiring]:
    if opts.sim:
        return _sim_factory
    return _real_factory


def _sim_factory(cfg: CellConfig, run_dir: Path, max_jobs: int | None) -> Wiring:
    if cfg.sim.backend == "fakes":
        return build_fake_services(cfg, run_dir, max_jobs)
    from controller.simcell import build_emulated_services

    wiring: Wiring = build_emulated_services(cfg, run_dir, max_jobs)
    return wiring


def _real_factory(cfg: CellConfig, run_dir: Path, max_jobs: int | None) -> Wiring:
    from controller.simcell import build_real_services

    wiring: Wiring = build_real_services(cfg, run_dir, max_jobs)
    return wiring
