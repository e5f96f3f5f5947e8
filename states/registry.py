"""State path → state class, per cell."""

from __future__ import annotations

from states.approach import Approach
from states.base import State
from states.grasp import GraspClose, GraspLift, GraspOpen, GraspVerify
from states.init import Init
from states.operator import Done, EStop, Failed, Paused
from states.perceive import Perceive
from states.plan import Plan
from states.recover import (
    RecoverDiagnose,
    RecoverHalt,
    RecoverRehome,
    RecoverRelease,
    RecoverRetreat,
)
from states.selfcheck import SelfCheck
from states.table import CellKind, leaf_paths, state_tree
from states.work import MillCut, MillPresent, MillRetract, TransferCarry, TransferRelease

_ALL: tuple[type[State], ...] = (
    Init,
    SelfCheck,
    Perceive,
    Plan,
    Approach,
    GraspOpen,
    GraspClose,
    GraspVerify,
    GraspLift,
    TransferCarry,
    TransferRelease,
    MillPresent,
    MillCut,
    MillRetract,
    RecoverHalt,
    RecoverDiagnose,
    RecoverRetreat,
    RecoverRelease,
    RecoverRehome,
    Paused,
    EStop,
    Done,
    Failed,
)


def build_states(cell: CellKind) -> dict[str, State]:
    """One instance per leaf state of ``cell``'s machine."""
    by_path = {cls.path: cls for cls in _ALL}
    return {p: by_path[p]() for p in leaf_paths(state_tree(cell))}
