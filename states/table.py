"""The cell machine as data: the state tree and the transition table, per cell.

``controller.machine`` builds a ``transitions`` HierarchicalMachine from this table;
``cellctl diagram`` prints it as Mermaid. Nested states are joined with ``_``
(``Grasp_Close``, ``Work_Mill_Cut``), as ``transitions`` names them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

CellKind = Literal["tools", "logs"]

SEP = "_"


class Event(StrEnum):
    """What can end a step or come from the operator: the triggers of the transition table.

    ``WAIT`` is no event: an operator state (``Paused``, ``EStop``, ``Done``, ``Failed``)
    waits for the operator's next command.
    """

    WAIT = ""
    ABORT = "abort"
    ARRIVED = "arrived"
    CARRIED = "carried"
    CLOSED = "closed"
    CUT = "cut"
    DIAGNOSED = "diagnosed"
    ESTOP = "estop"
    FAULT = "fault"
    HALTED = "halted"
    HOLDING_AT_START = "holding_at_start"
    INITIALISED = "initialised"
    JOINTS_DONE = "joints_done"
    LIFTED = "lifted"
    MAX_JOBS_REACHED = "max_jobs_reached"
    NEXT_JOINT = "next_joint"
    OBJECTS_LEFT = "objects_left"
    OPENED = "opened"
    PAUSE = "pause"
    PLANNED = "planned"
    PRESENTED = "presented"
    RELEASED = "released"
    RESET = "reset"
    RESUME_PLANNED = "resume_planned"
    RESUME_MILLING = "resume_milling"
    RETREATED = "retreated"
    SCENE_EMPTY = "scene_empty"
    SELF_CHECK_PASSED = "self_check_passed"
    STOP_REQUESTED = "stop_requested"
    TARGET_FOUND = "target_found"
    TO_FAILED = "to_failed"
    TO_INIT = "to_init"
    TO_PERCEIVE = "to_perceive"
    TO_PLAN = "to_plan"
    TO_SELFCHECK = "to_selfcheck"
    VERIFIED = "verified"


@dataclass(frozen=True)
class StateNode:
    """A state and its children (the first child is the initial substate)."""

    name: str
    children: tuple[StateNode, ...] = ()


@dataclass(frozen=True)
class Transition:
    """``trigger`` moves ``source`` to ``dest``.

    ``*`` stands for every working state, ``*-Recover`` for those outside ``Recover``.
    """

    trigger: Event
    source: str
    dest: str


GRASP = StateNode(
    "Grasp", (StateNode("Open"), StateNode("Close"), StateNode("Verify"), StateNode("Lift"))
)
RECOVER = StateNode(
    "Recover",
    (
        StateNode("Halt"),
        StateNode("Diagnose"),
        StateNode("Retreat"),
        StateNode("Release"),
        StateNode("Rehome"),
    ),
)
TRANSFER = StateNode("Transfer", (StateNode("Carry"), StateNode("Release")))
MILL = StateNode("Mill", (StateNode("Present"), StateNode("Cut"), StateNode("Retract")))


def state_tree(cell: CellKind) -> tuple[StateNode, ...]:
    """Top-level states of ``cell``'s machine."""
    work = StateNode("Work", (MILL, TRANSFER) if cell == "logs" else (TRANSFER,))
    return (
        StateNode("Init"),
        StateNode("SelfCheck"),
        StateNode("Perceive"),
        StateNode("Plan"),
        StateNode("Approach"),
        GRASP,
        work,
        RECOVER,
        StateNode("Paused"),
        StateNode("EStop"),
        StateNode("Done"),
        StateNode("Failed"),
    )


def leaf_paths(nodes: tuple[StateNode, ...], prefix: str = "") -> list[str]:
    """Full paths of the leaf states (where the machine actually rests)."""
    out: list[str] = []
    for n in nodes:
        path = prefix + n.name
        if n.children:
            out.extend(leaf_paths(n.children, path + SEP))
        else:
            out.append(path)
    return out


def all_paths(nodes: tuple[StateNode, ...], prefix: str = "") -> list[str]:
    """Full paths of every state, parents included."""
    out: list[str] = []
    for n in nodes:
        path = prefix + n.name
        out.append(path)
        out.extend(all_paths(n.children, path + SEP))
    return out


# States whose step does work and so can fault, be paused after, or time out.
OPERATOR_STATES = ("Paused", "EStop", "Done", "Failed")


def working_states(cell: CellKind) -> list[str]:
    """Leaf states that run a step (everything but Paused, EStop, Done, Failed)."""
    return [p for p in leaf_paths(state_tree(cell)) if p not in OPERATOR_STATES]


def transition_table(cell: CellKind) -> tuple[Transition, ...]:
    """Every transition of ``cell``'s machine, outcome events first, then faults and operator."""
    t = Transition
    common = [
        t(Event.INITIALISED, "Init", "SelfCheck"),
        t(Event.SELF_CHECK_PASSED, "SelfCheck", "Perceive"),
        t(Event.TARGET_FOUND, "Perceive", "Plan"),
        t(Event.SCENE_EMPTY, "Perceive", "Done"),
        t(Event.OBJECTS_LEFT, "Perceive", "Failed"),
        t(Event.STOP_REQUESTED, "Perceive", "Done"),
        t(Event.MAX_JOBS_REACHED, "Perceive", "Done"),
        t(Event.PLANNED, "Plan", "Approach"),
        t(Event.ARRIVED, "Approach", "Grasp_Open"),
        t(Event.OPENED, "Grasp_Open", "Grasp_Close"),
        t(Event.CLOSED, "Grasp_Close", "Grasp_Verify"),
        t(Event.VERIFIED, "Grasp_Verify", "Grasp_Lift"),
        t(Event.CARRIED, "Work_Transfer_Carry", "Work_Transfer_Release"),
        t(Event.RELEASED, "Work_Transfer_Release", "Perceive"),
    ]
    if cell == "logs":
        common += [
            t(Event.LIFTED, "Grasp_Lift", "Work_Mill_Present"),
            t(Event.PRESENTED, "Work_Mill_Present", "Work_Mill_Cut"),
            t(Event.CUT, "Work_Mill_Cut", "Work_Mill_Retract"),
            t(Event.NEXT_JOINT, "Work_Mill_Retract", "Work_Mill_Present"),
            t(Event.JOINTS_DONE, "Work_Mill_Retract", "Work_Transfer_Carry"),
            t(Event.JOINTS_DONE, "Work_Mill_Present", "Work_Transfer_Carry"),  # all booked
            # Restarted with a log in the jaws: its next joint, or on to the outfeed.
            t(Event.HOLDING_AT_START, "SelfCheck", "Plan"),
            t(Event.RESUME_MILLING, "Plan", "Work_Mill_Present"),
            t(Event.RESUME_PLANNED, "Plan", "Work_Transfer_Carry"),
        ]
    else:
        common.append(t(Event.LIFTED, "Grasp_Lift", "Work_Transfer_Carry"))
        # Restarted with a tool in the jaws: carry it on (states.selfcheck).
        common.append(t(Event.HOLDING_AT_START, "SelfCheck", "Plan"))
        common.append(t(Event.RESUME_PLANNED, "Plan", "Work_Transfer_Carry"))
    recover = [
        t(Event.HALTED, "Recover_Halt", "Recover_Diagnose"),
        t(Event.DIAGNOSED, "Recover_Diagnose", "Recover_Retreat"),
        t(Event.RETREATED, "Recover_Retreat", "Recover_Release"),
        t(Event.RELEASED, "Recover_Release", "Recover_Rehome"),
        t(Event.TO_PERCEIVE, "Recover_Rehome", "Perceive"),
        t(Event.TO_INIT, "Recover_Rehome", "Init"),
        t(Event.TO_SELFCHECK, "Recover_Rehome", "SelfCheck"),
        t(Event.TO_PLAN, "Recover_Rehome", "Plan"),
        t(Event.TO_FAILED, "Recover_Rehome", "Failed"),
    ]
    operator = [
        t(Event.FAULT, "*-Recover", "Recover_Halt"),
        t(Event.PAUSE, "*", "Paused"),
        t(Event.ESTOP, "*", "EStop"),
        t(Event.ESTOP, "Paused", "EStop"),
        t(Event.ESTOP, "Done", "EStop"),
        t(Event.ESTOP, "Failed", "EStop"),
        t(Event.RESET, "EStop", "SelfCheck"),
        t(Event.RESET, "Failed", "Init"),
        t(Event.ABORT, "*", "Failed"),
    ]
    return (*common, *recover, *operator)


def expand_source(cell: CellKind, source: str) -> list[str]:
    """The concrete source states of a transition."""
    if source == "*":
        return working_states(cell)
    if source == "*-Recover":
        return [p for p in working_states(cell) if not p.startswith("Recover")]
    return [source]
