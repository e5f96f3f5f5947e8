"""The cell machine: a locked, queued ``transitions`` HierarchicalMachine and its dispatcher.

The dispatcher is the process's main loop. It takes one event at a time from a priority
queue (operator and driver threads post there), fires the transition, and runs the new
state's ``on_enter`` step, whose outcome becomes the next event. Each step has the
state's timeout as its deadline; a watchdog stops the drivers if a step overruns it.

Operator semantics:
- ``pause`` holds after the current motion segment: the step's outcome is kept and the
  machine goes to ``Paused``; ``resume`` restores the state and delivers the outcome.
- ``stop`` finishes the current job, then ``Perceive`` ends in ``Done``.
- ``estop`` halts the arms at once (from the caller's thread: ``halt_all_now``, zero
  commanded velocity from each arm's next cycle, latched) and goes to ``EStop``; only
  ``reset`` leaves it, to ``SelfCheck``, and lifts the latch (``release_halt_all``). The
  controlled stop (``stop_all_now``, braking ramps) stays for the watchdog and the states.
  ``reset`` in ``Failed`` starts over at ``Init`` (devices are reconnected).
- ``skip`` turns the current job's next outcome into an ``operator_stop`` fault with the
  action ``skip_job``.
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import structlog
from transitions.extensions import LockedHierarchicalMachine

from common.errors import CellError
from controller.logs import CONTEXT
from controller.snapshot import MachineSnapshot
from states.base import Outcome, RunState, State, StepContext
from states.faults import Fault, FaultCause
from states.services import Services
from states.table import (
    OPERATOR_STATES,
    SEP,
    CellKind,
    Event,
    StateNode,
    expand_source,
    state_tree,
    transition_table,
    working_states,
)

log = structlog.get_logger()

PRIORITY_ESTOP = 0
PRIORITY_OPERATOR = 1
PRIORITY_OUTCOME = 2

WATCHDOG_GRACE_S = 1.0


@dataclass(order=True)
class _Queued:
    priority: int
    seq: int
    name: str = field(compare=False)
    fault: Fault | None = field(compare=False, default=None)
    generation: int | None = field(compare=False, default=None)
    # The job an operator's ``skip`` named (the job active when it was asked).
    job_id: int | None = field(compare=False, default=None)


def _transitions_states(nodes: tuple[StateNode, ...]) -> list[Any]:
    out: list[Any] = []
    for n in nodes:
        if n.children:
            out.append(
                {
                    "name": n.name,
                    "children": _transitions_states(n.children),
                    "initial": n.children[0].name,
                }
            )
        else:
            out.append(n.name)
    return out


class _Model:
    """The object ``transitions`` drives; ``state`` holds the full path."""

    state: str


class CellMachine:
    """Builds the machine for one cell and runs the dispatcher loop."""

    def __init__(
        self,
        cell: CellKind,
        states: dict[str, State],
        services: Services,
        timeout_for: Callable[[str], float],
        counts: Callable[[], dict[str, int]] | None = None,
    ) -> None:
        self.cell = cell
        self.states = states
        self.services = services
        self._halt = services.devices
        # Held while estop halts and posts, and while reset checks and lifts the latch, so
        # a reset can never lift the latch of an estop whose event is not yet handled.
        self._estop_lock = threading.Lock()
        self.timeout_for = timeout_for
        self._counts = counts
        self.run_state = RunState()
        self.model = _Model()
        self._working = set(working_states(cell))
        self.machine = LockedHierarchicalMachine(
            model=self.model,
            states=_transitions_states(state_tree(cell)),
            initial="Init",
            queued=True,
            auto_transitions=False,
            ignore_invalid_triggers=False,
            after_state_change=self._after_change,
        )
        for t in transition_table(cell):
            for src in expand_source(cell, t.source):
                self.machine.add_transition(t.trigger, src, t.dest)
        self._queue: queue.PriorityQueue[_Queued] = queue.PriorityQueue()
        self._seq = itertools.count()
        self._generation = 0
        self._lock = threading.Lock()
        self._pause_requested = False
        self._stop_requested = False
        # The job an operator asked to skip, until a step of that job is done.
        self._skip_job_id: int | None = None
        self._held: tuple[str, _Queued] | None = None
        self._last_fault: Fault | None = None
        self._started_mono = time.monotonic()
        self.visits: Counter[str] = Counter()
        self.faults_seen: Counter[str] = Counter()
        self._watch_deadline: float | None = None
        self._watch_gen = -1
        self._watch_fired = -1
        self._watch_stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="state-watchdog", daemon=True)
        self._quit = False
        self.visits["Init"] += 1
        self.fired: Counter[tuple[str, str, str]] = Counter()
        # Test and fault-injection seam: called with the state path before each step; a
        # returned Fault replaces the step's outcome.
        self.before_step: Callable[[str], Fault | None] | None = None
        # Observer of every transition and operator request (the plant's OPC UA server):
        # handed a frozen snapshot; it must return at once and never block (it is called
        # on the machine's thread and on the operator's).
        self.on_snapshot: Callable[[MachineSnapshot], None] | None = None
        self._snap_seq = itertools.count(1)
        self._previous_state = ""
        self._last_path = "Init"
        self._estop_pending = False
        self._resume_pending = False
        # Posted by an operator, not yet taken by the dispatcher (the snapshot shows them
        # at once: a step under way holds the queue until it returns).
        self._pause_posted = False
        self._stop_posted = False

    # -- thread-safe API for the operator socket and drivers -------------------

    def post(
        self,
        name: str,
        fault: Fault | None = None,
        priority: int = PRIORITY_OPERATOR,
        job_id: int | None = None,
    ) -> None:
        """Queue an event for the dispatcher (any thread)."""
        self._queue.put(_Queued(priority, next(self._seq), name, fault, job_id=job_id))

    def request(self, command: str) -> dict[str, Any]:
        """Operator command from any thread; returns the reply to show the operator."""
        state = self.state
        if command == "status":
            return {"ok": True, **self.status()}
        if command == "estop":
            with self._estop_lock:
                self._halt.halt_all_now()
                self._estop_pending = True
                self.post("estop", priority=PRIORITY_ESTOP)
            self._publish()
            return {"ok": True, "detail": "arms halted; entering EStop"}
        if command == "pause":
            if state in OPERATOR_STATES:
                return {"ok": False, "detail": f"cannot pause in {state}"}
            self._pause_posted = True
            self.post("_pause")
            self._publish()
            return {"ok": True, "detail": "pausing after the current motion segment"}
        if command == "resume":
            if state == "Paused":
                self._resume_pending = True
                self._publish()
            self.post("_resume")
            return {"ok": True, "detail": "resuming"}
        if command == "stop":
            self._stop_posted = True
            self.post("_stop")
            self._publish()
            return {"ok": True, "detail": "finishing the current job, then Done"}
        if command == "skip":
            job = self.run_state.job
            if job is None:
                return {"ok": False, "detail": "no active job to skip"}
            # It names the job: one that ends before the request is taken is not skipped,
            # and neither is the next.
            self.post("_skip", job_id=job.id)
            return {"ok": True, "detail": f"skipping job {job.id}"}
        if command == "reset":
            if state not in ("EStop", "Failed"):
                return {"ok": False, "detail": f"reset leaves EStop or Failed, not {state}"}
            self.post("reset")
            dest = "SelfCheck" if state == "EStop" else "Init"
            return {"ok": True, "detail": f"resetting to {dest}"}
        return {"ok": False, "detail": f"unknown command {command!r}"}

    @property
    def state(self) -> str:
        """Current full state path."""
        return str(self.model.state)

    def status(self) -> dict[str, Any]:
        """Snapshot for ``cellctl status``."""
        job = self.run_state.job
        fault = self._last_fault
        with self._lock:
            flags = {
                "pause_requested": self._pause_requested,
                "stop_requested": self._stop_requested,
            }
        return {
            "cell": self.cell,
            "state": self.state,
            "job": job.id if job else None,
            "job_label": job.label if job else None,
            "counts": self._counts() if self._counts else {},
            "uptime_s": round(time.monotonic() - self._started_mono, 3),
            "last_fault": (
                {"cause": fault.cause.value, "state": fault.state, "detail": fault.detail}
                if fault
                else None
            ),
            **flags,
        }

    # -- the dispatcher ----------------------------------------------------------

    def run(self, exit_states: tuple[str, ...] = ("Done",)) -> str:
        """Run until the machine rests in one of ``exit_states`` (or ``quit``)."""
        self._watchdog.start()
        try:
            CONTEXT.update(state=self.state)
            self._publish()
            self._enter_current()
            while not self._quit:
                if self.state in exit_states and self._queue.empty():
                    break
                try:
                    ev = self._queue.get(timeout=0.5)
                except queue.Empty:
                    continue
                self._handle(ev)
        finally:
            self._watch_stop.set()
            self._watchdog.join(timeout=2.0)
        return self.state

    def quit(self) -> None:
        """Make ``run`` return after the current event (any thread)."""
        self._quit = True
        self.post("_noop")

    def _handle(self, ev: _Queued) -> None:
        name = ev.name
        state = self.state
        if ev.generation is not None and ev.generation != self._generation:
            log.debug("stale_event_dropped", name=name)
            return
        if name == "_noop":
            return
        if name == "_pause":
            self._pause_posted = False
            if state == "Paused" or state in OPERATOR_STATES:
                self._publish()
                return
            with self._lock:
                self._pause_requested = True
            self._publish()
            return
        if name == "_resume":
            self._resume()
            return
        if name == "_stop":
            self._stop_posted = False
            with self._lock:
                self._stop_requested = True
            log.info("stop_requested")
            self._publish()
            return
        if name == "_skip":
            self._skip_job_id = ev.job_id
            return
        if name == "estop":
            self._estop_pending = False
            if state == "EStop":
                self._publish()
                return
            self._held = None
            with self._lock:
                self._pause_requested = False
            self._fire("estop")
            return
        if name == "reset":
            if state in ("EStop", "Failed"):
                if not self._release_halt():
                    log.warning("reset_superseded_by_estop")
                    return
                with self._lock:
                    self._stop_requested = False
                self._fire("reset")
            return
        # An outcome of the step just run.
        job = self.run_state.job
        if self._skip_job_id is not None and (job is None or job.id != self._skip_job_id):
            # The job named ended with the step under way when the request came.
            log.info("skip_dropped", job_id=self._skip_job_id, reason="job already ended")
            self._skip_job_id = None
        if state in self._working and self._skip_job_id is not None:
            self._skip_job_id = None
            if not state.startswith("Recover"):
                self.run_state.forced_action = "skip_job"
                ev = _Queued(
                    ev.priority, ev.seq, "fault", Fault(FaultCause.OPERATOR_STOP, state, "skip")
                )
                name = "fault"
        with self._lock:
            pause = self._pause_requested
        if pause and state in self._working:
            with self._lock:
                self._pause_requested = False
            self._held = (state, ev)
            self._fire("pause")
            return
        if name == "fault":
            self._on_fault(ev.fault)
            return
        self._fire(name)

    def _on_fault(self, fault: Fault | None) -> None:
        state = self.state
        if fault is None:
            fault = Fault(FaultCause.DRIVER_FAULT, state, "fault without cause")
        self._last_fault = fault
        self.faults_seen[fault.cause.value] += 1
        log.warning("fault_raised", cause=fault.cause.value, from_state=state, detail=fault.detail)
        if fault.cause is FaultCause.ESTOP:
            self._halt.halt_all_now()
            self._fire("estop")
            return
        if state.startswith("Recover"):
            log.error("recovery_failed", cause=fault.cause.value, detail=fault.detail)
            self._fire("abort")
            return
        self.run_state.fault = fault
        job = self.run_state.job
        if job is None:
            self.run_state.jobless_faults += 1
        else:
            self.run_state.jobless_faults = 0
            self.services.jobs.record_fault(job.id, Fault(fault.cause, state))
        self._fire("fault")

    def _release_halt(self) -> bool:
        """Lift the arms' halt latch unless an estop is still queued; True if lifted."""
        with self._estop_lock:
            with self._queue.mutex:
                pending = any(q.name == "estop" for q in self._queue.queue)
            if not pending:
                self._halt.release_halt_all()
            return not pending

    def _resume(self) -> None:
        self._resume_pending = False
        if self.state != "Paused":
            with self._lock:
                self._pause_requested = False
            self._publish()
            return
        held = self._held
        self._held = None
        if held is None:
            log.error("resume_without_held_state")
            return
        back, ev = held
        self.machine.set_state(back, model=self.model)
        self._previous_state, self._last_path = "Paused", back
        CONTEXT.update(state=back)
        self._publish()
        log.info("cell_resumed", state=back)
        self._handle(_Queued(ev.priority, ev.seq, ev.name, ev.fault, None))

    def _fire(self, trigger: str) -> None:
        before = self.state
        ok = bool(self.model.trigger(trigger))  # type: ignore[attr-defined]
        if not ok:
            log.error("transition_refused", trigger=trigger, state=before)
            return
        self.fired[(before, trigger, self.state)] += 1
        self._enter_current()

    def _after_change(self) -> None:
        path = self.state
        self.visits[path] += 1
        job = self.run_state.job
        CONTEXT.update(state=path, job=job.id if job else None)
        self._previous_state, self._last_path = self._last_path, path
        self._publish()

    def snapshot(self) -> MachineSnapshot:
        """This moment of the machine (any thread)."""
        job = self.run_state.job
        fault = self._last_fault
        with self._lock:
            pause, stop = self._pause_requested, self._stop_requested
        return MachineSnapshot(
            seq=next(self._snap_seq),
            mono_s=time.monotonic(),
            wall_s=time.time(),
            cell=self.cell,
            state=self.state,
            previous_state=self._previous_state,
            job_id=job.id if job else None,
            job_label=job.label if job else None,
            counts=self._counts() if self._counts else {},
            fault_cause=fault.cause.value if fault else None,
            fault_state=fault.state if fault else None,
            fault_detail=fault.detail if fault else None,
            pause_requested=pause or self._pause_posted,
            stop_requested=stop or self._stop_posted,
            estop_pending=self._estop_pending,
            resume_pending=self._resume_pending,
        )

    def publish_snapshot(self) -> None:
        """Hand the observer a fresh snapshot now (the runner's final counts)."""
        self._publish()

    def _publish(self) -> None:
        """Hand the observer a snapshot; whatever it does wrong, the machine goes on."""
        observer = self.on_snapshot
        if observer is None:
            return
        try:
            observer(self.snapshot())
        except Exception:
            log.exception("snapshot_observer_failed")

    def _enter_current(self) -> None:
        path = self.state
        log.info("state_entered")
        step = self.states[path]
        self._generation += 1
        gen = self._generation
        timeout_s = self.timeout_for(path) if path in self._working else 3600.0
        start = time.monotonic()
        ctx = StepContext(
            cell=self.cell,
            services=self.services,
            run=self.run_state,
            deadline_mono_s=start + timeout_s,
            stop_requested=self._is_stop_requested,
        )
        self._watch_gen = gen
        self._watch_deadline = start + timeout_s + WATCHDOG_GRACE_S
        try:
            injected = self.before_step(path) if self.before_step is not None else None
            outcome = Outcome(Event.FAULT, injected) if injected is not None else step.on_enter(ctx)
        except CellError as exc:
            outcome = Outcome.failed(FaultCause.DRIVER_FAULT, path, str(exc))
        except Exception:
            log.exception("state_step_crashed")
            self._watch_deadline = None
            self._post_outcome(Outcome(Event.ABORT), gen)
            return
        finally:
            self._watch_deadline = None
        elapsed = time.monotonic() - start
        if path in self._working and elapsed > timeout_s and outcome.event != Event.FAULT:
            outcome = Outcome.failed(
                FaultCause.TIMEOUT, path, f"step took {elapsed:.2f} s (timeout {timeout_s} s)"
            )
        job = self.run_state.job
        CONTEXT.update(job=job.id if job else None)
        if outcome.event:
            self._post_outcome(outcome, gen)

    def _post_outcome(self, outcome: Outcome, gen: int) -> None:
        self._queue.put(
            _Queued(PRIORITY_OUTCOME, next(self._seq), outcome.event, outcome.fault, gen)
        )

    def _is_stop_requested(self) -> bool:
        with self._lock:
            return self._stop_requested

    def _watch(self) -> None:
        while not self._watch_stop.wait(0.1):
            deadline = self._watch_deadline
            gen = self._watch_gen
            if deadline is not None and time.monotonic() > deadline and self._watch_fired != gen:
                self._watch_fired = gen
                log.error("state_overran_timeout", generation=gen)
                self.services.devices.stop_all_now()


def mermaid(cell: CellKind) -> str:
    """The machine as a Mermaid ``stateDiagram-v2`` (every state and substate)."""
    lines = ["stateDiagram-v2", "    [*] --> Init"]

    def emit(nodes: tuple[StateNode, ...], prefix: str, indent: str) -> None:
        for n in nodes:
            path = prefix + n.name
            if n.children:
                lines.append(f'{indent}state "{n.name}" as {path} {{')
                lines.append(f"{indent}    [*] --> {path}{SEP}{n.children[0].name}")
                emit(n.children, path + SEP, indent + "    ")
                lines.append(f"{indent}}}")
            else:
                lines.append(f'{indent}state "{n.name}" as {path}')

    emit(state_tree(cell), "", "    ")
    for t in transition_table(cell):
        for src in expand_source(cell, t.source):
            lines.append(f"    {src} --> {t.dest}: {t.trigger}")
    lines.append("    note right of Paused: resume returns to the state that was held")
    lines.append("    Done --> [*]")
    return "\n".join(lines) + "\n"
