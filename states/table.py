"""The cell machine as data: the state tree and the transition table, per cell.

``controller.machine`` builds a ``transitions`` HierarchicalMachine from this table;
``cellctl diagram`` prints it as Mermaid. Nested states are joined with ``_``
(``Grasp_Close``, ``Work_Mill_Cut``), as ``transitions`` names them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

CellKind = Literal["tools", "logs"]

SEP = "_"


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

    trigger: str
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
        t("initialised", "Init", "SelfCheck"),
        t("self_check_passed", "SelfCheck", "Perceive"),
        t("target_found", "Perceive", "Plan"),
        t("scene_empty", "Perceive", "Done"),
        t("stop_requested", "Perceive", "Done"),
        t("max_jobs_reached", "Perceive", "Done"),
        t("planned", "Plan", "Approach"),
        t("arrived", "Approach", "Grasp_Open"),
        t("opened", "Grasp_Open", "Grasp_Close"),
        t("closed", "Grasp_Close", "Grasp_Verify"),
        t("verified", "Grasp_Verify", "Grasp_Lift"),
        t("carried", "Work_Transfer_Carry", "Work_Transfer_Release"),
        t("released", "Work_Transfer_Release", "Perceive"),
    ]
    if cell == "logs":
        common += [
            t("lifted", "Grasp_Lift", "Work_Mill_Present"),
            t("presented", "Work_Mill_Present", "Work_Mill_Cut"),
            t("cut", "Work_Mill_Cut", "Work_Mill_Retract"),
            t("next_joint", "Work_Mill_Retract", "Work_Mill_Present"),
            t("joints_done", "Work_Mill_Retract", "Work_Transfer_Carry"),
        ]
    else:
        common.append(t("lifted", "Grasp_Lift", "Work_Transfer_Carry"))
        # Restarted with a tool in the jaws: carry it on (states.selfcheck).
        common.append(t("holding_at_start", "SelfCheck", "Plan"))
        common.append(t("resume_planned", "Plan", "Work_Transfer_Carry"))
    recover = [
        t("halted", "Recover_Halt", "Recover_Diagnose"),
        t("diagnosed", "Recover_Diagnose", "Recover_Retreat"),
        t("retreated", "Recover_Retreat", "Recover_Release"),
        t("released", "Recover_Release", "Recover_Rehome"),
        t("to_perceive", "Recover_Rehome", "Perceive"),
        t("to_init", "Recover_Rehome", "Init"),
        t("to_selfcheck", "Recover_Rehome", "SelfCheck"),
        t("to_plan", "Recover_Rehome", "Plan"),
        t("to_failed", "Recover_Rehome", "Failed"),
    ]
    operator = [
        t("fault", "*-Recover", "Recover_Halt"),
        t("pause", "*", "Paused"),
        t("estop", "*", "EStop"),
        t("estop", "Paused", "EStop"),
        t("estop", "Done", "EStop"),
        t("estop", "Failed", "EStop"),
        t("reset", "EStop", "SelfCheck"),
        t("reset", "Failed", "Init"),
        t("abort", "*", "Failed"),
    ]
    return (*common, *recover, *operator)


def expand_source(cell: CellKind, source: str) -> list[str]:
    """The concrete source states of a transition."""
    if source == "*":
        return working_states(cell)
    if source == "*-Recover":
        return [p for p in working_states(cell) if not p.startswith("Recover")]
    return [source]
