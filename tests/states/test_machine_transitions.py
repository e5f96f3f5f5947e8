"""Every transition of the table, every fault cause from every state, every timeout, and
the operator commands, exercised on in-process fake cells.

Each test records the transitions it fired; the last test checks that together they
cover the whole table of both cells.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from cellharness import CellRun, run_fake_cell
from conftest import POLICY

from controller.machine import CellMachine
from states.faults import FAULTS_BY_STATE, Fault, FaultCause
from states.table import expand_source, transition_table, working_states

FIRED: Counter[tuple[str, str, str, str]] = Counter()
SCENARIOS_RUN: set[str] = set()


def _record(cell: str, run: CellRun, scenario: str) -> None:
    for (src, trig, dst), n in run.machine.fired.items():
        FIRED[(cell, src, trig, dst)] += n
    SCENARIOS_RUN.add(scenario)


def _once(path: str, action: Any) -> Any:
    """A hook that calls ``action(machine)`` on the first entry into ``path`` only."""
    done: set[str] = set()

    def hook(machine: CellMachine, p: str) -> Fault | None:
        if p == path and path not in done:
            done.add(path)
            return action(machine)  # type: ignore[no-any-return]
        return None

    return hook


def _enter_recover_for(state: str) -> Any:
    """For a Recover state, a hook that raises one drift in Approach so Recover is entered."""
    first = _once("Approach", lambda m: Fault(FaultCause.COORDINATE_DRIFT, "Approach", "x"))

    def pre(machine: CellMachine, path: str) -> Fault | None:
        return first(machine, path) if state.startswith("Recover") else None  # type: ignore[no-any-return]

    return pre


def _cells_with(state: str) -> list[str]:
    return [c for c in ("tools", "logs") if state in working_states(c)]  # type: ignore[arg-type]


FAULT_CASES = [
    (cell, state, cause)
    for state, causes in FAULTS_BY_STATE.items()
    for cell in _cells_with(state)
    for cause in causes
]

REGRASP_POLICY = POLICY.replace('slip = "retry_perceive"', 'slip = "regrasp"')
HALT_POLICY = POLICY.replace('ik_unreachable = "skip_job"', 'ik_unreachable = "halt"')


def test_happy_path_tools() -> None:
    """A tool cell with three tools ends in Done with three jobs done and no fault."""
    run = run_fake_cell(n_objects=3)
    _record("tools", run, "happy_tools")
    s = run.summary
    assert (s.final_state, s.done, s.skipped, s.failed) == ("Done", 3, 0, 0)
    assert ("Perceive", "scene_empty", "Done") in run.machine.fired
    assert s.faults == {}


def test_happy_path_logs() -> None:
    """A log cell mills two joints per log, then transfers it; every log is done."""
    run = run_fake_cell(cell="logs", n_objects=2)
    _record("logs", run, "happy_logs")
    assert run.summary.done == 2
    fired = run.machine.fired
    assert fired[("Work_Mill_Retract", "next_joint", "Work_Mill_Present")] == 2
    assert fired[("Work_Mill_Retract", "joints_done", "Work_Transfer_Carry")] == 2


@pytest.mark.parametrize("cell", ["tools", "logs"])
def test_max_jobs_ends_run(cell: str) -> None:
    """``--max-jobs`` stops the run in Done once that many jobs are closed."""
    run = run_fake_cell(cell=cell, n_objects=4, max_jobs=2)
    _record(cell, run, f"max_jobs_{cell}")
    assert run.summary.closed_this_run == 2
    assert ("Perceive", "max_jobs_reached", "Done") in run.machine.fired


@pytest.mark.parametrize(("cell", "state", "cause"), FAULT_CASES)
def test_fault_is_routed_to_recover_and_policy_applied(
    cell: str, state: str, cause: FaultCause
) -> None:
    """A fault raised in a state goes to Recover and the policy's action is taken."""
    run = run_fake_cell(
        cell=cell,
        n_objects=2,
        hook=_once(state, lambda m: Fault(cause, state, "injected")),
    )
    _record(cell, run, f"fault_{cell}_{state}_{cause.value}")
    fired = run.machine.fired
    assert fired[(state, "fault", "Recover_Halt")] == 1
    assert fired[("Recover_Halt", "halted", "Recover_Diagnose")] >= 1
    assert run.machine.faults_seen[cause.value] == 1
    s = run.summary
    action = {
        FaultCause.IK_UNREACHABLE: "skip_job",
        FaultCause.OPERATOR_STOP: "skip_job",
        FaultCause.ESTOP: "halt",
    }.get(cause, "retry")
    if cause is FaultCause.ESTOP:
        # estop as a cause goes straight to EStop, never through Recover.
        pytest.fail("estop is not a state fault")
    job_bound = state not in ("Init", "SelfCheck", "Perceive")
    if (state, cause) == ("Plan", FaultCause.IK_UNREACHABLE):
        # The fakes' keys are stable (as a log's scan name): an object skipped for want of a
        # grasp is tried again once the other one is done (controller.jobbook.given_up).
        assert (s.done, s.skipped) == (2, 1)
    elif action == "skip_job" and job_bound:
        # The skipped object is still on the bed: the run does not end in Done.
        assert (s.done, s.skipped) == (1, 1)
        assert ("Perceive", "objects_left", "Failed") in fired
        assert s.final_state == "Failed"
        return
    else:
        assert (s.done, s.skipped) == (2, 0)
    assert s.final_state == "Done"
    if state == "Init":
        assert ("Recover_Rehome", "to_init", "Init") in fired
    elif state == "SelfCheck":
        assert ("Recover_Rehome", "to_selfcheck", "SelfCheck") in fired
    else:
        assert ("Recover_Rehome", "to_perceive", "Perceive") in fired


@pytest.mark.parametrize("cell", ["tools", "logs"])
def test_regrasp_goes_back_to_plan(cell: str) -> None:
    """With ``slip = regrasp`` a slip during lift re-plans the same job and counts an attempt."""
    run = run_fake_cell(
        cell=cell,
        n_objects=1,
        policy=REGRASP_POLICY,
        hook=_once("Grasp_Lift", lambda m: Fault(FaultCause.SLIP, "Grasp_Lift", "injected")),
        keep_dir=None,
    )
    _record(cell, run, f"regrasp_{cell}")
    assert ("Recover_Rehome", "to_plan", "Plan") in run.machine.fired
    assert run.summary.done == 1


@pytest.mark.parametrize("cell", ["tools", "logs"])
def test_halt_policy_ends_in_failed(cell: str) -> None:
    """With ``ik_unreachable = halt`` the job fails and the cell goes to Failed."""
    run = run_fake_cell(
        cell=cell,
        n_objects=2,
        policy=HALT_POLICY,
        hook=_once("Plan", lambda m: Fault(FaultCause.IK_UNREACHABLE, "Plan", "injected")),
    )
    _record(cell, run, f"halt_{cell}")
    assert ("Recover_Rehome", "to_failed", "Failed") in run.machine.fired
    assert run.summary.final_state == "Failed"
    assert run.summary.failed == 1


def test_retry_budget_spent_skips_job() -> None:
    """A job that keeps missing is retried up to its budget, then skipped."""
    attempts = {"n": 0}

    def hook(machine: CellMachine, path: str) -> Fault | None:
        job = machine.run_state.job
        if path == "Grasp_Verify" and job is not None and job.id == 1:
            attempts["n"] += 1
            return Fault(FaultCause.COORDINATE_DRIFT, path, "always drifts")
        return None

    run = run_fake_cell(n_objects=2, max_attempts=3, hook=hook)
    _record("tools", run, "budget")
    assert attempts["n"] == 3
    assert (run.summary.done, run.summary.skipped) == (1, 1)


def test_natural_faults_from_fakes() -> None:
    """Faults raised by the fakes themselves (drive fault, lost grip, missed frame) recover."""

    box: dict[str, Any] = {}

    def setup(machine: CellMachine, wiring: Any) -> None:
        box["inj"] = wiring.injector
        wiring.injector.inject("move:picker:approach")
        wiring.injector.inject("slip")

    def later(machine: CellMachine) -> None:
        box["inj"].inject("frame")
        box["inj"].inject("perception_miss")

    run = run_fake_cell(n_objects=3, setup=setup, hook=_once("Perceive", later))
    _record("tools", run, "natural")
    seen = run.machine.faults_seen
    assert seen["driver_fault"] >= 1
    assert seen["slip"] >= 1
    assert seen["timeout"] >= 1  # the dropped frame
    assert seen["perception_miss"] >= 1
    assert run.summary.done == 3


WORKING = {c: working_states(c) for c in ("tools", "logs")}  # type: ignore[arg-type]
TIMEOUT_CASES = [(c, s) for c in ("tools", "logs") for s in WORKING[c]]


@pytest.mark.parametrize(("cell", "state"), TIMEOUT_CASES)
def test_every_state_times_out(cell: str, state: str) -> None:
    """A step that overruns its state's timeout is the fault ``timeout``."""
    timeouts = f"[timeouts_s]\ndefault = 5.0\n{state} = 0.05\n"

    def slow(machine: CellMachine) -> None:
        time.sleep(0.12)

    slow_hook = _once(state, slow)
    pre = _enter_recover_for(state)

    def hook(machine: CellMachine, path: str) -> Fault | None:
        return pre(machine, path) or slow_hook(machine, path)  # type: ignore[no-any-return]

    run = run_fake_cell(cell=cell, n_objects=1, timeouts=timeouts, hook=hook)
    _record(cell, run, f"timeout_{cell}_{state}")
    assert run.machine.faults_seen["timeout"] == 1
    if state.startswith("Recover"):
        # A fault inside Recover needs the operator: Failed, the job kept as pending.
        assert (state, "abort", "Failed") in run.machine.fired
        assert (run.summary.final_state, run.summary.pending) == ("Failed", 1)
    else:
        assert (state, "fault", "Recover_Halt") in run.machine.fired


def test_motion_longer_than_deadline_times_out() -> None:
    """A motion that cannot finish before the state's deadline ends as ``timeout``."""
    run = run_fake_cell(
        n_objects=1,
        motion_time_s=0.2,
        timeouts="[timeouts_s]\ndefault = 5.0\nApproach = 0.05\n",
        max_jobs=1,
    )
    assert run.machine.faults_seen["timeout"] >= 1
    assert ("Approach", "fault", "Recover_Halt") in run.machine.fired


PAUSE_CASES = TIMEOUT_CASES


@pytest.mark.parametrize(("cell", "state"), PAUSE_CASES)
def test_pause_and_resume_from_every_working_state(cell: str, state: str) -> None:
    """Pause holds after the state's step; resume continues where it was."""

    def hook(machine: CellMachine, path: str) -> Fault | None:
        if path == state and "p" not in flags:
            flags.add("p")
            assert machine.request("pause")["ok"]
            if state.startswith("Recover") or state in ("Init", "SelfCheck"):
                return None
        if path == "Paused" and "r" not in flags:
            flags.add("r")
            machine.request("resume")
        return None

    flags: set[str] = set()
    inject = state.startswith("Recover")
    if inject:
        first = _once("Approach", lambda m: Fault(FaultCause.COORDINATE_DRIFT, "Approach", "x"))

        def hook2(machine: CellMachine, path: str) -> Fault | None:
            return first(machine, path) or hook(machine, path)

        run = run_fake_cell(cell=cell, n_objects=1, hook=hook2)
    else:
        run = run_fake_cell(cell=cell, n_objects=1, hook=hook)
    _record(cell, run, f"pause_{cell}_{state}")
    assert run.machine.fired[(state, "pause", "Paused")] == 1
    assert run.summary.final_state == "Done"
    assert run.summary.done == 1


ESTOP_CASES = [(c, s) for c in ("tools", "logs") for s in [*WORKING[c], "Paused", "Done"]]


@pytest.mark.parametrize(("cell", "state"), ESTOP_CASES)
def test_estop_from_every_state_and_reset(cell: str, state: str) -> None:
    """An estop goes to EStop from any state; only reset leaves it, to SelfCheck."""
    flags: set[str] = set()
    pre = _enter_recover_for(state)

    def hook(machine: CellMachine, path: str) -> Fault | None:
        f = pre(machine, path)
        if f is not None:
            return f  # type: ignore[no-any-return]
        if state == "Paused" and path == "Approach" and "pp" not in flags:
            flags.add("pp")
            machine.request("pause")
            return None
        if path == state and "e" not in flags:
            flags.add("e")
            assert machine.request("estop")["ok"]
            return None
        if path == "EStop" and "r" not in flags:
            flags.add("r")
            assert machine.request("reset")["ok"]
        return None

    run = run_fake_cell(cell=cell, n_objects=1, hook=hook)
    _record(cell, run, f"estop_{cell}_{state}")
    fired = run.machine.fired
    assert sum(n for (s, t, d), n in fired.items() if t == "estop" and d == "EStop") == 1
    assert fired[("EStop", "reset", "SelfCheck")] == 1
    assert run.summary.final_state == "Done"
    assert run.summary.done == 1  # the job was put back, then done after the reset


ABORT_CASES = TIMEOUT_CASES


@pytest.mark.parametrize(("cell", "state"), ABORT_CASES)
def test_step_crash_fails_cell_without_losing_job(cell: str, state: str) -> None:
    """A bug in a step sends the cell to Failed; the job returns to pending; reset resumes."""
    flags: set[str] = set()
    pre = _enter_recover_for(state)

    def hook(machine: CellMachine, path: str) -> Fault | None:
        f = pre(machine, path)
        if f is not None:
            return f  # type: ignore[no-any-return]
        if path == state and "c" not in flags:
            flags.add("c")
            raise RuntimeError("bug in a step")
        if path == "Failed" and "r" not in flags:
            flags.add("r")
            assert machine.request("reset")["ok"]
        return None

    run = run_fake_cell(cell=cell, n_objects=1, hook=hook)
    _record(cell, run, f"abort_{cell}_{state}")
    assert run.machine.fired[(state, "abort", "Failed")] == 1
    assert run.machine.fired[("Failed", "reset", "Init")] == 1
    assert run.summary.done == 1


def test_estop_from_failed() -> None:
    """An estop in Failed goes to EStop too."""
    flags: set[str] = set()

    def hook(machine: CellMachine, path: str) -> Fault | None:
        if path == "Plan" and "c" not in flags:
            flags.add("c")
            raise RuntimeError("bug")
        if path == "Failed" and "e" not in flags:
            flags.add("e")
            machine.request("estop")
        if path == "EStop" and "r" not in flags:
            flags.add("r")
            machine.request("reset")
        return None

    for cell in ("tools", "logs"):
        flags.clear()
        run = run_fake_cell(cell=cell, n_objects=1, hook=hook)
        _record(cell, run, f"estop_failed_{cell}")
        assert ("Failed", "estop", "EStop") in run.machine.fired


def test_stop_finishes_job_then_done() -> None:
    """``stop`` lets the current job finish, then Perceive ends the run in Done."""

    def stop(machine: CellMachine) -> None:
        machine.request("stop")

    for cell in ("tools", "logs"):
        run = run_fake_cell(cell=cell, n_objects=3, hook=_once("Grasp_Close", stop))
        _record(cell, run, f"stop_{cell}")
        assert ("Perceive", "stop_requested", "Done") in run.machine.fired
        assert (run.summary.done, run.summary.pending) == (1, 0)


def test_skip_skips_current_job() -> None:
    """``skip`` turns the current job's next outcome into operator_stop and skips it."""

    def skip(machine: CellMachine) -> None:
        assert machine.request("skip")["ok"]

    run = run_fake_cell(n_objects=2, hook=_once("Approach", skip))
    assert run.machine.faults_seen["operator_stop"] == 1
    assert (run.summary.done, run.summary.skipped) == (1, 1)


@pytest.mark.parametrize("cell", ["tools", "logs"])
def test_skip_of_a_job_that_ends_first_skips_nothing_else(cell: str) -> None:
    """A ``skip`` asked during a job's last step (the job is done before the request is
    taken) is dropped: it named that job, and the next one is worked as usual."""
    named: list[int] = []

    def skip(machine: CellMachine) -> None:
        reply = machine.request("skip")
        assert reply["ok"]
        named.append(int(reply["detail"].rsplit(" ", 1)[1]))

    run = run_fake_cell(cell=cell, n_objects=2, hook=_once("Work_Transfer_Release", skip))
    assert named == [1]
    assert run.machine.faults_seen["operator_stop"] == 0
    assert (run.summary.done, run.summary.skipped) == (2, 0)


def test_a_restart_holding_a_tool_finishes_its_transfer(tmp_path: Path) -> None:
    """A controller killed mid-transfer left its job active and the tool in the jaws: the
    next one carries that tool on to its bin and books the job done, without a new
    approach, and then works the rest of the bed as usual."""
    from cells.fakes import FakeWorld
    from controller.jobs import JobStore

    world = FakeWorld(tmp_path, "tools", 3, seed=3)
    obj = world.grab("obj000")
    assert obj is not None
    store = JobStore(tmp_path).open()
    job = store.add("tools", obj["label"], "obj000", {"p_base_m": obj["p_base_m"]})
    store.activate(job.id)
    store.close()
    run = run_fake_cell(n_objects=3, keep_dir=tmp_path)
    _record("tools", run, "resume_held_tools")
    fired = run.machine.fired
    assert fired[("SelfCheck", "holding_at_start", "Plan")] == 1
    assert fired[("Plan", "resume_planned", "Work_Transfer_Carry")] == 1
    assert (run.summary.done, run.summary.recovered_after_crash) == (3, 1)
    after = FakeWorld(tmp_path, "tools", 3, seed=3)
    held = after.find("obj000")
    assert held is not None
    assert (held["state"], held["drops"]) == ("binned", 1)
    with JobStore(tmp_path).open() as s:
        rec = s.get(job.id)
    assert (rec.status, rec.grasp_used, rec.crash_recoveries) == ("done", "resumed", 1)


def _log_job_killed_mid_milling(
    tmp_path: Path, cut: tuple[str, ...], held: bool, grasp: bool = True
) -> int:
    """A log job left active by a killed controller: ``cut`` booked, the log in the rail
    gripper when ``held``, its grasp kept when ``grasp``."""
    from cells.fakes import FakeWorld
    from controller.jobs import JobStore

    world = FakeWorld(tmp_path, "logs", 2, seed=3)
    obj = world.find("obj000")
    assert obj is not None
    if held:
        assert world.grab("obj000") is not None
    with JobStore(tmp_path) as store:
        job = store.add("logs", obj["label"], "obj000", {"p_base_m": obj["p_base_m"]})
        store.activate(job.id)
        if grasp:
            store.hold_grasp(job.id, {"key": "obj000"})
        for j in cut:
            store.book_pocket(job.id, j, 1e-4)
    return job.id


def _cuts(tmp_path: Path) -> list[str]:
    import json

    lines = (tmp_path / "logs" / "cellctl.jsonl").read_text().splitlines()
    return [
        d["label"]
        for d in map(json.loads, lines)
        if d["event"] == "segment_done" and str(d.get("label", "")).startswith("cut:")
    ]


def test_a_restart_holding_a_log_cuts_only_the_joints_not_booked(tmp_path: Path) -> None:
    """Killed after J0 was booked, the log still in the jaws and the milling robot stopped
    away from home: the restart homes the milling robot only (the handling robot keeps the
    log where it is), plans the rest from the kept grasp, cuts J1 alone, carries the log
    out and books the job done; every joint is booked once."""
    import numpy as np

    from controller.jobs import JobStore

    job_id = _log_job_killed_mid_milling(tmp_path, ("J0",), held=True)

    def setup(machine: CellMachine, wiring: Any) -> None:
        wiring.services.devices.arm("milling")._q = np.full(6, 0.5)
        wiring.services.devices.arm("handling")._q = np.full(6, 0.3)  # holding the log

    run = run_fake_cell(cell="logs", n_objects=2, setup=setup, keep_dir=tmp_path)
    _record("logs", run, "resume_held_log")
    fired = run.machine.fired
    assert fired[("SelfCheck", "holding_at_start", "Plan")] == 1
    assert fired[("Plan", "resume_milling", "Work_Mill_Present")] == 1
    assert (run.summary.done, run.summary.recovered_after_crash) == (2, 1)
    import json

    lines = (tmp_path / "logs" / "cellctl.jsonl").read_text().splitlines()
    moved = [d["moves"] for d in map(json.loads, lines) if d["event"] == "arm_away_from_home"]
    assert moved == [["retreat", "home"]]  # the milling robot's; the handling one holds
    assert _cuts(tmp_path).count("cut:J0") == 1  # the other log's; the held one's J1 only
    assert _cuts(tmp_path).count("cut:J1") == 2
    with JobStore(tmp_path) as store:
        rec = store.get(job_id)
        assert (rec.status, rec.grasp_used) == ("done", "resumed")
        assert list(store.pockets(job_id)) == ["J0", "J1"]
        assert [e for _, e, _ in store.events(job_id)].count("pocket_cut") == 2


def test_a_restart_holding_a_log_with_every_joint_cut_carries_it_out(tmp_path: Path) -> None:
    """Killed after its last joint was booked: the restart carries the log to the outfeed
    without cutting anything of it."""
    job_id = _log_job_killed_mid_milling(tmp_path, ("J0", "J1"), held=True)
    run = run_fake_cell(cell="logs", n_objects=2, keep_dir=tmp_path)
    _record("logs", run, "resume_held_log_all_cut")
    assert run.machine.fired[("Plan", "resume_planned", "Work_Transfer_Carry")] == 1
    assert run.summary.done == 2
    assert _cuts(tmp_path) == ["cut:J0", "cut:J1"]  # the other log's
    from controller.jobs import JobStore

    with JobStore(tmp_path) as store:
        assert store.get(job_id).status == "done"


def test_a_log_found_not_held_goes_back_with_its_pockets(tmp_path: Path) -> None:
    """Killed after J0 was booked, but the jaws are empty at the restart (the log lies on
    the infeed again): it is picked again from Perceive and only J1 is cut."""
    job_id = _log_job_killed_mid_milling(tmp_path, ("J0",), held=False)
    run = run_fake_cell(cell="logs", n_objects=2, keep_dir=tmp_path)
    assert run.machine.fired[("SelfCheck", "holding_at_start", "Plan")] == 0
    assert run.summary.done == 2
    assert sorted(_cuts(tmp_path)) == ["cut:J0", "cut:J1", "cut:J1"]
    from controller.jobs import JobStore

    with JobStore(tmp_path) as store:
        assert list(store.pockets(job_id)) == ["J0", "J1"]


@pytest.mark.parametrize(("crashes", "done"), [(3, True), (10, False)])
def test_restarts_do_not_spend_a_jobs_attempts_until_too_many(
    tmp_path: Path, crashes: int, done: bool
) -> None:
    """A job whose attempts were all cut short by controller restarts (3 of the policy's
    3) is worked as usual: a restart is not its failure. Ten restarts in its work and it
    is skipped, saying why."""
    from cells.fakes import FakeWorld
    from controller.jobs import JobStore

    world = FakeWorld(tmp_path, "tools", 2, seed=3)
    obj = world.find("obj000")
    assert obj is not None
    with JobStore(tmp_path) as store:
        job = store.add("tools", obj["label"], "obj000", {"p_base_m": obj["p_base_m"]})
        for _ in range(crashes):
            store.activate(job.id)
            store.recover_after_crash()
    run = run_fake_cell(n_objects=2, keep_dir=tmp_path)
    with JobStore(tmp_path) as store:
        rec = store.get(job.id)
    if done:
        assert rec.status == "done"
        assert run.summary.done == 2
    else:
        assert rec.status == "skipped"
        assert rec.last_fault == "the controller restarted 10 times while working it"
        assert run.summary.done == 1


def test_a_restart_with_empty_jaws_looks_for_the_interrupted_job_again(tmp_path: Path) -> None:
    """The same crash, but the tool fell back onto the bed: the job is found and picked
    again from Perceive (no resume)."""
    from controller.jobs import JobStore

    store = JobStore(tmp_path).open()
    job = store.add("tools", "drill", "obj000", {})
    store.activate(job.id)
    store.close()
    run = run_fake_cell(n_objects=3, keep_dir=tmp_path)
    assert run.machine.fired[("SelfCheck", "holding_at_start", "Plan")] == 0
    assert run.summary.done == 3


@pytest.mark.parametrize("cell", ["tools", "logs"])
def test_an_arm_found_away_from_home_goes_home_before_the_self_check(
    cell: str, tmp_path: Path
) -> None:
    """A restart finds the arm where it stopped: SelfCheck first takes it straight up and
    home (the open-close test then closes on air), then the run goes on as usual."""
    import json

    import numpy as np

    def setup(machine: CellMachine, wiring: Any) -> None:
        role = wiring.services.arm_roles[0]
        wiring.services.devices.arm(role)._q = np.full(6, 0.5)

    run = run_fake_cell(cell=cell, n_objects=2, setup=setup, keep_dir=tmp_path)
    _record(cell, run, f"away_from_home_{cell}")
    lines = [
        json.loads(ln) for ln in (tmp_path / "logs" / "cellctl.jsonl").read_text().splitlines()
    ]
    moved = [ln for ln in lines if ln["event"] == "arm_away_from_home"]
    assert [m["moves"] for m in moved] == [["retreat", "home"]]
    assert moved[0]["state"] == "SelfCheck"
    assert run.summary.done == 2


def test_table_fully_covered() -> None:
    """Together the tests above fire every transition of both cells' tables."""
    if len(SCENARIOS_RUN) < 100:
        pytest.skip("run the whole module to check coverage")
    missing = []
    for cell in ("tools", "logs"):
        for t in transition_table(cell):  # type: ignore[arg-type]
            for src in expand_source(cell, t.source):  # type: ignore[arg-type]
                if FIRED[(cell, src, t.trigger, t.dest)] == 0:
                    missing.append(f"{cell}: {src} --{t.trigger}--> {t.dest}")
    assert not missing, "\n".join(missing)
