"""What a state may call: the services handed to it, as Protocols and value objects.

States know these seams only. The controller wires real drivers (or emulator-backed
ones in ``--sim``), perception and planning behind them; unit tests of states hand in
the in-process fakes of ``cells.fakes``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.base import Arm, Camera, DigitalOut, Gripper, JointPath
from states.faults import Fault, FaultCause, RecoveryAction
from states.table import CellKind


@dataclass(frozen=True)
class DeviceCheck:
    """One line of the self-check table."""

    device: str
    ok: bool
    detail: str = ""
    reachable: bool = True  # False: the device could not be connected at all


class Devices(Protocol):
    """The cell's devices by role (``picker``, ``handling``, ``milling`` ...)."""

    def connect_all(self, timeout_s: float) -> list[DeviceCheck]:
        """Connect every configured device; one check per device."""

    def self_check(self, timeout_s: float) -> list[DeviceCheck]:
        """Paper 001's S0: arm state, gripper open-close test, one camera frame."""

    def arm(self, role: str) -> Arm:
        """The arm playing ``role``."""

    def gripper(self, role: str) -> Gripper:
        """The gripper playing ``role``."""

    def camera(self) -> Camera:
        """The cell camera."""

    def outputs(self) -> DigitalOut | None:
        """Digital outputs (spindle, feed), if the cell has any."""

    def hold(self, gripper_role: str, duration_s: float) -> bool:
        """Keep still for ``duration_s`` watching the grip; False as soon as it slips."""

    def stop_all_now(self) -> None:
        """Stop every moving device at once, braking (a controlled stop); thread-safe and
        non-blocking."""

    def halt_all_now(self) -> None:
        """The emergency stop: halt every arm (zero commanded velocity from the next
        cycle, latched until ``release_halt_all``) and stop every gripper; thread-safe
        and non-blocking."""

    def release_halt_all(self) -> None:
        """Lift the halt latch: the arms may move again (the machine's ``reset``)."""

    def close_all(self) -> None:
        """Release every device."""


class Outline(StrEnum):
    """Where a target's outline came from, and so what its measured points bound."""

    MASK = "mask"  # a rendered or segmented instance mask: the object's own outline
    RELIEF = "relief"  # a box-only detection's depth relief: bounds the object from above


@dataclass(frozen=True, eq=False)
class Seen:
    """What perception measured of a target beyond its pose and extent (base frame, m).

    Arrays are read-only. Tools: ``points_base_m`` is the silhouette at mid-height (where
    the planner measures the width at a grasp station) and ``com_base_m`` the centre of
    the seen volume. Both cells: ``obstacles_base_m`` holds every other object's points
    (what the opened jaws must clear). Logs: ``fit_rmse_m`` is the registration's residual.
    """

    points_base_m: NDArray[np.float64] | None = None
    com_base_m: NDArray[np.float64] | None = None
    outline: Outline = Outline.MASK
    obstacles_base_m: NDArray[np.float64] | None = None
    fit_rmse_m: float | None = None
    pose_from_earlier_view: bool = False
    # Tools in a heap: which object each obstacle point belongs to (an index into
    # ``obstacle_names``, -1 for relief no mask explains: a stone, a twig, a tool nobody
    # recognised), and the names ("<label> <key>") of the targets lying on this one.
    obstacle_ids: NDArray[np.int32] | None = None
    obstacle_names: tuple[str, ...] = ()
    under: tuple[str, ...] = ()


@dataclass(frozen=True)
class Target:
    """Something perception found: what, where (base frame), how sure, and what was seen."""

    key: str
    label: str
    score: float
    T_base_obj: NDArray[np.float64]
    extent_m: tuple[float, float, float]
    seen: Seen = field(default_factory=Seen)
    # Where earlier attempts of this target's job gripped and failed (base frame x, y of
    # the grasp point; ``RunState.failed_grasps``): a planner tries other places first.
    tried_grasps_base_m: tuple[tuple[float, float], ...] = ()
    # Nothing in the heap has a grasp whose jaws clear the neighbours (``Perceive``): the
    # planner takes the one that meets the fewest of their points.
    least_blocked: bool = False

    @property
    def p_base_m(self) -> NDArray[np.float64]:
        """Position in the base frame."""
        return self.T_base_obj[:3, 3]


# The label of a job opened on relief no detection named (``Percept.unknown``): its class
# is what it weighs as once lifted (``Grasp_Lift``).
UNKNOWN_LABEL = "unknown"


@dataclass(frozen=True)
class Percept:
    """What one call to perception returned."""

    targets: tuple[Target, ...]
    quality_ok: bool
    frames_used: int
    source: str
    detail: str = ""
    # True when a target's key names the same physical object across calls (simulation
    # ground truth); a requeued job is then matched by key only, never by proximity.
    keys_stable: bool = False
    # Tool-sized relief on the bed that no mask explains, one description each: with no
    # target left, the bed is not empty while one is there.
    unrecognised: tuple[str, ...] = ()
    # Where something stands on the bed in this frame (base frame, m, thinned; None when
    # not measured): a tool a detector missed in one frame still stands where it lay.
    relief_base_m: NDArray[np.float64] | None = None
    # The tool-sized relief of ``unrecognised`` localised as targets (label
    # ``UNKNOWN_LABEL``, score 0, a ``RELIEF`` outline), in its order: what the cell may
    # pick and name by its weight when nothing else is left.
    unknown: tuple[Target, ...] = ()


class Perception(Protocol):
    """What ``Perceive`` calls."""

    source: str

    def perceive(self, cell: CellKind, timeout_s: float) -> Percept:
        """Detect and localise the cell's objects."""


@dataclass(frozen=True)
class Segment:
    """A joint path for the arm playing ``role``."""

    role: str
    path: JointPath


# Over the drop point the jaws open at least this far past the width they hold, unless
# the grasp's planner asks for another clearance (``GraspSpec.release_clearance_m``).
RELEASE_CLEARANCE_M = 0.03


@dataclass(frozen=True)
class GraspSpec:
    """How to close on the object."""

    gripper_role: str
    open_width_m: float
    grasp_width_m: float
    force_n: float
    speed_m_s: float
    expected_width_m: float
    width_tolerance_m: float
    # A gripper with a second axis (the log cell's rail: jaw distance L) sets it before
    # it opens; None leaves it where it is.
    spacing_m: float | None = None
    # How much further the jaws may still close after contact while they hold (a Fin
    # Ray's 2δ(F) squeeze, which its position shows where the fingers deform).
    squeeze_m: float = 0.0
    # How far past the width they hold the jaws open to let go: over the drop point
    # (the plan's release opening, if wider, stands) and in Recover.
    release_clearance_m: float = RELEASE_CLEARANCE_M


@dataclass(frozen=True)
class MillStep:
    """One design joint: present the log, cut the pocket, retract."""

    joint_id: str
    present: tuple[Segment, ...]
    cut: tuple[Segment, ...]
    retract: tuple[Segment, ...]
    spindle_output: str
    feed_m_s: float
    tolerance_m: float


@dataclass(frozen=True)
class CellPlan:
    """Everything the motion states need for one job, or why there is no plan."""

    ok: bool
    cause: FaultCause | None = None
    reason: str = ""
    grasp_label: str = ""
    approach: tuple[Segment, ...] = ()  # free moves to the pregrasp, over the objects
    descend: tuple[Segment, ...] = ()  # pregrasp → grasp pose, once the jaws are open
    grasp: GraspSpec | None = None
    lift: tuple[Segment, ...] = ()
    mill: tuple[MillStep, ...] = ()
    carry: tuple[Segment, ...] = ()
    release_width_m: float = 0.0
    meta: Mapping[str, Any] = field(default_factory=dict)
    # What a restart needs to plan the rest of the work with the object held as this plan
    # grasps it (JSON-able; the log cell's grasp on the log); kept in the job book.
    hold: Mapping[str, Any] = field(default_factory=dict)

    @property
    def centre_tcp_m(self) -> tuple[float, float, float] | None:
        """Where the held object's centre sits in the jaws (TCP frame, m), as the planner
        wrote it in ``meta``; None when it did not."""
        c = self.meta.get("centre_tcp_m")
        if c is None or len(c) != 3:
            return None
        return (float(c[0]), float(c[1]), float(c[2]))

    @property
    def ends_tcp_m(self) -> tuple[tuple[float, float, float], ...]:
        """Where the held object's two ends sit in the jaws (TCP frame, m), as the planner
        wrote them in ``meta``; none when it did not."""
        ends = self.meta.get("ends_tcp_m") or ()
        return tuple((float(e[0]), float(e[1]), float(e[2])) for e in ends if len(e) == 3)

    @property
    def rider_kg(self) -> float:
        """What rides along with the held tool, of its own class, as ``Grasp_Lift`` weighed
        it (``meta["rider_kg"]``); 0 when nothing does."""
        return float(self.meta.get("rider_kg") or 0.0)


@dataclass(frozen=True)
class WorkDone:
    """What of a job's work the job book holds as done: the log cell's joints booked cut
    (``Jobs.book_pocket``) and the grasp its object is held with (``CellPlan.hold``)."""

    joints: tuple[str, ...] = ()
    grasp: Mapping[str, Any] = field(default_factory=dict)


NOTHING_DONE = WorkDone()


class Planner(Protocol):
    """What ``Plan`` and ``Recover`` call."""

    source: str

    def plan(
        self, target: Target, q_by_role: Mapping[str, tuple[float, ...]], done: WorkDone = ...
    ) -> CellPlan:
        """A full plan for one target from the arms' current joints, leaving out the work
        ``done`` holds (the joints a log already has)."""

    def resume_transfer(
        self, label: str, q_by_role: Mapping[str, tuple[float, ...]], done: WorkDone = ...
    ) -> CellPlan:
        """The rest of the work for an object the gripper already holds when the
        controller starts (it was restarted mid-job), from wherever the arms stand: a
        tool's carry and release into ``label``'s bin; a log's joints not in ``done``
        (planned from ``done.grasp``), then its carry to the outfeed."""

    def grasp_blocked(self, target: Target) -> str:
        """Why no grasp of ``target`` clears its neighbours ("" when one does): what
        blocked it, for the log and the fault text."""

    def blocked_points(self, target: Target) -> int | None:
        """The fewest of the neighbours' measured points any grasp of ``target`` meets
        with its jaws (0 when one is clear); None when the object has no grasp to
        check."""

    def drops_into(
        self,
        label: str,
        role: str,
        q_rad: tuple[float, ...],
        qd_rad_s: tuple[float, ...] | None = None,
        centre_tcp_m: tuple[float, float, float] | None = None,
        ends_tcp_m: Sequence[tuple[float, float, float]] = (),
    ) -> bool:
        """True when an object let go by ``role``'s gripper with the arm at ``q_rad``
        (its joints moving at ``qd_rad_s``) falls into ``label``'s drop point (a tool's
        bin): the carry watches the grip and asks this where the jaws lost their object.
        ``centre_tcp_m`` and ``ends_tcp_m``: where the object's centre and ends sit in
        the jaws (TCP frame; None and none: the TCP)."""

    def retreat(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """A safe move away from wherever ``role``'s arm stopped (straight up, as a rule)."""

    def home(self, role: str, q_rad: tuple[float, ...]) -> tuple[Segment, ...]:
        """A move to ``role``'s home configuration."""


class Milling(Protocol):
    """Measures what a cut achieved (the sim's cutting model, a probe on a real cell)."""

    def joint_error_m(self, joint_id: str) -> float:
        """Deviation of the last milled joint from its design (m)."""


class JobStatus(StrEnum):
    """Where a job stands: ``pending → active → done | skipped | failed``."""

    PENDING = "pending"
    ACTIVE = "active"
    DONE = "done"  # its object was handled (a tool in its bin, a log milled and laid out)
    SKIPPED = "skipped"  # given up on by the policy; the object is left where it is
    FAILED = "failed"  # the policy failed the job (``fail_job``)

    @property
    def terminal(self) -> bool:
        """True for the statuses a job never leaves."""
        return self in (JobStatus.DONE, JobStatus.SKIPPED, JobStatus.FAILED)


@dataclass(frozen=True)
class JobInfo:
    """The parts of a job a state needs."""

    id: int
    label: str
    object_key: str | None
    attempts: int
    hint: Mapping[str, Any]
    last_fault: str = ""  # "<cause> in <state>: <detail>" of its last fault, or a note
    last_cause: FaultCause | None = None  # the last fault's cause (None: a note, or none)
    last_fault_state: str = ""  # the state the last fault came from
    release_begun: bool = False  # the jaws were told to open over its bin, not yet booked
    done: WorkDone = field(default_factory=WorkDone)  # the log cell's booked work
    crash_recoveries: int = 0  # attempts a controller restart cut short

    @property
    def spent_attempts(self) -> int:
        """Attempts that count against the budget: those a controller restart cut short
        are not the job's failures (a restart goes on with it, or looks for it again)."""
        return self.attempts - self.crash_recoveries


class Jobs(Protocol):
    """The job book as states see it."""

    def active(self) -> JobInfo | None:
        """The active job, if any."""

    def next_pending(self) -> JobInfo | None:
        """The oldest pending job."""

    def pending(self) -> tuple[JobInfo, ...]:
        """Every pending job, oldest first."""

    def interrupted(self) -> JobInfo | None:
        """The job that was active when the previous controller process died (pending
        again since this one started), while it is still pending."""

    def create(self, target: Target) -> JobInfo:
        """A new pending job for ``target``."""

    def activate(self, job_id: int, target: Target | None) -> JobInfo:
        """Make a pending job active (one more attempt), bound to ``target`` if found."""

    def finish(
        self,
        job_id: int,
        status: JobStatus,
        cycle_time_s: float | None,
        grasp_used: str,
        fault: Fault | str,
    ) -> None:
        """Close a job as done, skipped or failed; ``fault``: what ended it (or a note)."""

    def begin_release(self, job_id: int) -> None:
        """Commit the intent to release an active job's tool over its bin, before the jaws
        open; ``finish`` (done) or ``requeue`` clears it."""

    def complete_release(self, job_id: int, note: str) -> None:
        """Book as done a job whose release was begun and whose tool has left the jaws
        (a restart or a recovery found them empty)."""

    def abandon_release(self, job_id: int) -> None:
        """Forget a begun release: the tool is still in the jaws and is carried again."""

    def hold_grasp(self, job_id: int, grasp: Mapping[str, Any]) -> None:
        """Keep the grasp (``CellPlan.hold``) an active job's object is held with."""

    def book_pocket(self, job_id: int, joint_id: str, error_m: float | None) -> None:
        """Book one joint of an active job cut, as it is finished (once per joint)."""

    def requeue(self, job_id: int, fault: Fault | str) -> None:
        """Return an active job to pending after a fault (or with a note)."""

    def record_fault(self, job_id: int, fault: Fault) -> None:
        """Note a fault on a job that stays active."""

    def count_attempt(self, job_id: int) -> JobInfo:
        """Count a regrasp as an attempt."""

    def given_up(self, target: Target, keys_stable: bool = False) -> bool:
        """True if ``target`` is the object of a skipped or failed job (leave it be)."""

    def follow(self, job_id: int, target: Target) -> JobInfo:
        """A pending job's object was pushed, not carried off: it is ``target`` now, where
        that lies and of the class it is seen as; the job stays pending."""

    def relabel(self, job_id: int, label: str, note: str) -> JobInfo:
        """An active job's object is of another class than it was booked as (it was
        weighed): the job is that class's from now on, with ``note`` in its history."""

    def book_unnamed(self, label: str, hint: Mapping[str, Any], note: str) -> JobInfo:
        """Book, closed as failed at once, an object no look named that went where the
        book would otherwise not say (``label``: its class as best known)."""

    def finished_this_run(self) -> int:
        """Jobs closed since this process started."""


@dataclass(frozen=True)
class LoadChange:
    """What left the flange between two reads of the arm's joint torques at one pose."""

    mass_kg: float
    residual_nm: float  # rms of the torque change a single load does not explain


class LoadModel(Protocol):
    """What a cell's objects weigh and how the arm's torques weigh them."""

    def class_mass_kg(self, label: str) -> float | None:
        """What a tool of ``label`` weighs (None: unknown)."""

    def label_by_mass(self, mass_kg: float) -> str:
        """The class whose tool weighs nearest ``mass_kg``."""

    def load_left(
        self,
        role: str,
        q_rad: tuple[float, ...],
        torques_before_nm: tuple[float, ...],
        torques_after_nm: tuple[float, ...],
    ) -> LoadChange:
        """The load that left ``role``'s flange between the two reads at ``q_rad``."""

    def tare_poses(self, role: str) -> tuple[tuple[float, ...], ...]:
        """Joints where ``role``'s empty arm is read at rest to learn what it holds
        itself (``learn_empty_arm``); none: it is not learnt."""

    def learn_empty_arm(
        self,
        role: str,
        q_rad: tuple[tuple[float, ...], ...],
        torques_nm: tuple[tuple[float, ...], ...],
    ) -> EmptyArmFit:
        """Learn what ``role``'s empty arm holds at any pose from reads at rest at
        ``q_rad`` (each row one pose); its fit says how well (``EmptyArmFit.ok``)."""

    def empty_arm_checks(
        self, role: str, q_rad: tuple[float, ...], torques_nm: tuple[float, ...]
    ) -> bool:
        """True when an empty arm already learnt (kept from an earlier run) explains
        this read of ``role``'s empty arm at rest: it need not be learnt again."""

    def load_held(
        self, role: str, q_rad: tuple[float, ...], torques_nm: tuple[float, ...]
    ) -> LoadChange | None:
        """What ``role``'s flange holds, from one read at rest at ``q_rad`` against what
        the empty arm holds there; None where that is not known (nothing learnt, or a
        pose the learning poses do not tell)."""

    def recarry(
        self,
        label: str,
        role: str,
        q_rad: tuple[float, ...],
        force_n: float,
        centre_tcp_m: tuple[float, float, float] | None = None,
        mass_kg: float | None = None,
    ) -> tuple[Segment, ...]:
        """The carry and release into ``label``'s bin from ``role``'s arm at ``q_rad``,
        loaded as a tool of ``label`` gripped with ``force_n`` (a lifted tool weighed
        as another class than its label), the held tool's centre (``centre_tcp_m``, in
        the TCP frame; None: the TCP) over the bin's centre; timed for a load of
        ``mass_kg`` (a tool and a rider of its class; None: the class's weight); none
        when that bin is not reachable or the grip cannot hold the load."""


@dataclass(frozen=True)
class EmptyArmFit:
    """How well reads of the empty arm at rest explain what it holds at any pose."""

    ok: bool
    poses: int
    rms_nm: float  # the fit's residual over its own reads
    detail: str = ""  # why not, when not ok


@dataclass(frozen=True)
class LoadCheck:
    """Weigh what each release lets go of (``Work_Transfer_Release``): more than the
    tool's class by over ``tolerance_kg`` + ``tolerance_fraction`` of it went into the
    bin with it, and the next look books what no look named."""

    model: LoadModel
    tolerance_kg: float = 0.2
    tolerance_fraction: float = 0.1
    # A lifted tool is weighed too (``Grasp_Lift``, against the empty arm ``SelfCheck``
    # learnt): one within ``redirect_tolerance_kg`` of another class's weight and over
    # twice that from its own label's goes to that class's bin, its job relabelled.
    weigh_lift: bool = True
    redirect_tolerance_kg: float = 0.04
    # Heavier than its label by over this, and not another class by its weight: a
    # neighbour rides on the lifted tool; it is set back down (``Grasp_Lift``).
    rider_min_kg: float = 0.15
    # Over the bin, a tool that weighs as another class is carried on to that class's bin
    # (``Work_Transfer_Release``). Off: of the 3 times it acted in the benches, twice the
    # tool ended on the floor with its job booked done (B80 27502, B81 27701); with it
    # off such a release is weighed and put back ("released as another") instead.
    redirect_over_bin: bool = False

    def tolerance_for(self, expected_kg: float) -> float:
        """How far a weighed release may stand from ``expected_kg`` (kg)."""
        return self.tolerance_kg + self.tolerance_fraction * max(expected_kg, 0.0)


@dataclass(frozen=True)
class RecoveryPolicy:
    """Cause → action, the per-job attempt budget, and what a spent budget means."""

    actions: Mapping[FaultCause, RecoveryAction]
    max_attempts_per_job: int
    on_budget_spent: str  # "skip_job" | "fail_job"


@dataclass(frozen=True)
class Services:
    """Everything a state may use."""

    devices: Devices
    perception: Perception
    planner: Planner
    jobs: Jobs
    policy: RecoveryPolicy
    arm_roles: tuple[str, ...] = ()  # the first carries the gripper (the picker, KUKA #1)
    gripper_role: str = ""
    milling: Milling | None = None
    hold_s: float = 0.0
    max_jobs: int | None = None
    # How often the carry reads the gripper while the arm moves (0: only at the end).
    grip_watch_period_s: float = 0.0
    # Look for the next object from over the drop point, while the carry goes on
    # (``states.lookahead``); the next ``Perceive`` takes that look if the job was booked.
    perceive_while_carrying: bool = False
    perceive_timeout_s: float = 10.0  # such a look's own limit (the Perceive state's)
    # Open the jaws to the grasp's width during the approach (``states.approach``).
    open_while_approaching: bool = False
    # A target scored under this is picked only when none scored at or over it can be
    # (``states.perceive.pick_order``).
    sure_score: float = 0.0
    # Weigh each tool release with the arm's joint torques (None: not weighed).
    load_check: LoadCheck | None = None
