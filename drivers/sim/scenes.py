"""Seeded scene specs for both cells and the loader that puts them into a pybullet client.

Tools cell (paper 001 Table 19): scenario A places 3–5 tools well apart; scenario B drops
5–8 tools onto a small patch so they stack and occlude each other. Logs cell: 1–4 logs lie
across the infeed, touching or apart. Every scene has a ballast condition (Table 12), a
lighting condition (sun, overcast, shadow), a camera pose ``T_base_cam`` (OpenCV camera
frame: x right, y down, z along the optical axis) with optional jitter, and distractor stones.

``generate_scene`` is pure (the same arguments, the same spec). ``build_scene`` loads a
spec into a pybullet client and lets scenario-B drops settle for a bounded number of
steps; the pybullet world is the base frame. Instance ids: targets 1..n, distractor
distractors (stones, clutter) from ``STONE_INSTANCE_BASE``, the ground 0; distractors and
the ground render as background in the masks.
"""

from __future__ import annotations

import enum
import functools
import itertools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
import structlog
import trimesh
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from drivers.sim import textures
from drivers.sim.textures import Ballast, Lighting
from drivers.sim.tools import CLASS_IDS, CLASS_NAMES, GeneratedTool, T_from_xyz_rpy, generate_tool

log = structlog.get_logger()

STONE_INSTANCE_BASE = 1001
GROUND_INSTANCE_ID = 0
LOG_CLASS_ID = 0
_TIME_STEP_S = 1.0 / 240.0


class Scenario(enum.Enum):
    """Paper 001 Table 19: A isolated, B cluttered (random stacking, partial occlusion)."""

    A = "A"
    B = "B"


class ObjectKind(enum.Enum):
    """What an object in a scene is."""

    TOOL = "tool"
    LOG = "log"
    STONE = "stone"
    CLUTTER = "clutter"  # twigs, bolts, scraps: distractors like the stones

    @property
    def is_target(self) -> bool:
        """True for what a detector should find (tools, logs); distractors are background."""
        return self in (ObjectKind.TOOL, ObjectKind.LOG)


class LogLike(Protocol):
    """What a scene needs of a generated log (``drivers.sim.logs.GeneratedLog``)."""

    @property
    def mesh(self) -> trimesh.Trimesh: ...
    @property
    def mass_kg(self) -> float: ...
    @property
    def com_m(self) -> Any: ...


LogFactory = Callable[[int], LogLike]


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object of a scene: what it is, the seed that regenerates it, its start pose."""

    instance_id: int
    kind: ObjectKind
    class_name: str  # tool class, "log" or "stone"
    class_id: int  # tool class id, LOG_CLASS_ID, or -1 for stones
    seed: int
    T_base_obj: NDArray[np.float64]  # start (drop) pose; read rest poses after build_scene
    specular: float = 0.0  # 0..1 shine (depth holes, highlights)
    size_m: float = 0.0  # stones: nominal diameter


@dataclass(frozen=True)
class SceneConfig:
    """Where scenes go and how busy they are; one per cell (see ``default_config``)."""

    workspace_centre_m: tuple[float, float] = (0.47, 0.0)  # the ballast bed of layout.py
    workspace_size_m: tuple[float, float] = (0.46, 0.66)
    ground_z_m: float = 0.0
    ground_size_m: float = 1.2
    # layout.ToolCellLayout's camera: 0.85 m from the bed centre, 14° off vertical.
    camera_xyz_m: tuple[float, float, float] = (0.2444, 0.0, 0.8248)
    camera_look_at_m: tuple[float, float, float] = (0.45, 0.0, 0.0)
    camera_jitter_m: float = 0.0  # std of the camera position jitter
    camera_jitter_rad: float = 0.0  # std of the camera rotation jitter
    tools_a: tuple[int, int] = (3, 5)
    tools_b: tuple[int, int] = (5, 8)
    logs: tuple[int, int] = (1, 4)
    stones: tuple[int, int] = (4, 10)
    clutter: tuple[int, int] = (0, 3)  # twigs, bolts and scraps among the ballast
    separation_m: float = 0.04  # scenario A: least gap between tool footprints
    cluster_radius_m: float = 0.10  # scenario B: spread of the drop points
    settle_steps: int = 480  # most physics steps (1/240 s) to let drops come to rest
    ground_friction: float = 1.4  # pybullet multiplies it with the object's μ
    # The inside of the bed's tray walls (x_min, x_max, y_min, y_max, m) where the world
    # has them (``layout.BedTray``; the sim host sets it from its layout): stones are
    # dropped inside, scenario A's footprints keep inside, a tool resting outside is off
    # the bed. None: no walls (the datasets' renders).
    tray_inner_xy_m: tuple[float, float, float, float] | None = None


def default_config(cell: str) -> SceneConfig:
    """The default scene config of ``cell`` ("tools" or "logs")."""
    if cell == "tools":
        return SceneConfig()
    if cell == "logs":
        return SceneConfig(
            workspace_centre_m=(1.8, 0.0),
            workspace_size_m=(1.6, 2.4),
            ground_size_m=4.0,
            camera_xyz_m=(1.8, 0.0, 3.2),
            camera_look_at_m=(1.8, 0.0, 0.0),
            stones=(0, 0),
            clutter=(0, 0),
            settle_steps=240,
            ground_friction=1.0,
        )
    raise ValueError(f"unknown cell {cell!r}; expected 'tools' or 'logs'")


@dataclass(frozen=True, eq=False)
class SceneSpec:
    """A whole scene: objects with start poses, conditions, camera pose. Frozen."""

    cell: str
    scenario: Scenario
    seed: int
    objects: tuple[SceneObject, ...]
    distractors: tuple[SceneObject, ...]
    ballast: Ballast
    lighting: Lighting
    T_base_cam: NDArray[np.float64]
    light_dir_base: tuple[float, float, float]  # unit vector toward the light
    ground_z_m: float
    ground_size_m: float
    ground_centre_m: tuple[float, float]
    settle_steps: int
    ground_friction: float
    logs_touching: bool = False
    extras: dict[str, object] = field(default_factory=dict)

    def object_by_instance(self) -> dict[int, SceneObject]:
        """All objects and distractors keyed by instance id."""
        return {o.instance_id: o for o in (*self.objects, *self.distractors)}


def _ro(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


def T_look_at(
    eye_m: NDArray[np.float64] | tuple[float, ...],
    target_m: NDArray[np.float64] | tuple[float, ...],
    down_hint: tuple[float, float, float] = (-1.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """``T_base_cam`` (OpenCV axes) of a camera at ``eye_m`` looking at ``target_m``.

    ``down_hint`` is the base direction that should point down the image (+y_cam).
    """
    eye, tgt = np.asarray(eye_m, dtype=np.float64), np.asarray(target_m, dtype=np.float64)
    z = tgt - eye
    z /= np.linalg.norm(z)
    y = np.asarray(down_hint, dtype=np.float64)
    y = y - z * float(y @ z)
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("down_hint is parallel to the optical axis")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


@functools.lru_cache(maxsize=256)
def _tool(class_name: str, seed: int) -> GeneratedTool:
    return generate_tool(class_name, seed)


def tool_for(obj: SceneObject) -> GeneratedTool:
    """The generated tool of a tool object (cached); ``ValueError`` for other kinds."""
    if obj.kind is not ObjectKind.TOOL:
        raise ValueError(f"instance {obj.instance_id} is a {obj.kind.value}, not a tool")
    return _tool(obj.class_name, obj.seed)


def _default_log_factory(seed: int) -> LogLike:
    from drivers.sim import logs

    result: LogLike = logs.generate_log(seed)
    return result


def _footprint_radius(tool: GeneratedTool) -> float:
    ext = tool.mesh.extents
    return float(np.hypot(ext[0], ext[1]) / 2.0)


def _camera_pose(cfg: SceneConfig, rng: np.random.Generator) -> NDArray[np.float64]:
    T = T_look_at(cfg.camera_xyz_m, cfg.camera_look_at_m)
    if cfg.camera_jitter_m > 0.0 or cfg.camera_jitter_rad > 0.0:
        J = np.eye(4)
        J[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, cfg.camera_jitter_rad, 3)).as_matrix()
        J[:3, 3] = rng.normal(0.0, cfg.camera_jitter_m, 3)
        T = T @ J
    return T


def footprint_corners(tool: GeneratedTool, T_base_obj: NDArray[np.float64]) -> NDArray[np.float64]:
    """(4, 2) base-frame xy corners of a tool's footprint rectangle at a pose."""
    lo, hi = tool.mesh.bounds
    corners = np.array(
        [[lo[0], lo[1], 0, 1], [hi[0], lo[1], 0, 1], [hi[0], hi[1], 0, 1], [lo[0], hi[1], 0, 1]]
    )
    out: NDArray[np.float64] = (T_base_obj @ corners.T).T[:, :2]
    return out


def footprint_gap_m(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Separating gap between two convex footprints (SAT); negative when they overlap."""
    best = -np.inf
    for poly in (a, b):
        for k in range(len(poly)):
            edge = poly[(k + 1) % len(poly)] - poly[k]
            n = np.array([-edge[1], edge[0]]) / (np.linalg.norm(edge) + 1e-12)
            pa, pb = a @ n, b @ n
            best = max(best, float(pb.min() - pa.max()), float(pa.min() - pb.max()))
    return best


# Scenario A's footprints and the stones keep this far inside the tray's walls.
TRAY_CLEARANCE_M = 0.01


def _inside_tray(cfg: SceneConfig, pts_xy: NDArray[np.float64], margin_m: float) -> bool:
    """Whether every xy point lies inside the tray's walls by ``margin_m`` (True: no tray)."""
    if cfg.tray_inner_xy_m is None:
        return True
    x0, x1, y0, y1 = cfg.tray_inner_xy_m
    x, y = pts_xy[:, 0], pts_xy[:, 1]
    return bool(np.all((x >= x0 + margin_m) & (x <= x1 - margin_m)
                       & (y >= y0 + margin_m) & (y <= y1 - margin_m)))  # fmt: skip


def _place_tools_a(
    rng: np.random.Generator, cfg: SceneConfig, tools: list[GeneratedTool]
) -> list[tuple[int, NDArray[np.float64]]]:
    cx, cy = cfg.workspace_centre_m
    sx, sy = cfg.workspace_size_m
    placed: list[NDArray[np.float64]] = []
    poses: list[tuple[int, NDArray[np.float64]]] = []
    for i, tool in enumerate(tools):
        for _ in range(300):
            yaw = rng.uniform(-np.pi, np.pi)
            x = cx + rng.uniform(-sx / 2, sx / 2)
            y = cy + rng.uniform(-sy / 2, sy / 2)
            T = T_from_xyz_rpy((x, y, cfg.ground_z_m + 0.002), (0.0, 0.0, yaw))
            fp = footprint_corners(tool, T)
            inside = bool(np.all(np.abs(fp - (cx, cy)) <= (sx / 2 + 0.05, sy / 2 + 0.05)))
            inside = inside and _inside_tray(cfg, fp, TRAY_CLEARANCE_M)
            if inside and all(footprint_gap_m(fp, q) > cfg.separation_m for q in placed):
                placed.append(fp)
                poses.append((i, T))
                break
    return poses


def _place_tools_b(
    rng: np.random.Generator, cfg: SceneConfig, tools: list[GeneratedTool]
) -> list[tuple[int, NDArray[np.float64]]]:
    cx, cy = cfg.workspace_centre_m
    sx, sy = cfg.workspace_size_m
    ccx = cx + rng.uniform(-sx / 6, sx / 6)
    ccy = cy + rng.uniform(-sy / 6, sy / 6)
    poses: list[tuple[int, NDArray[np.float64]]] = []
    z = cfg.ground_z_m + 0.002
    xy: list[tuple[float, float]] = []
    for k, tool in enumerate(tools):
        if k == 0:
            x, y = ccx, ccy
        else:  # drop over an earlier tool so that tools stack and occlude
            bx, by = xy[int(rng.integers(len(xy)))]
            x = bx + rng.normal(0.0, cfg.cluster_radius_m / 3)
            y = by + rng.normal(0.0, cfg.cluster_radius_m / 3)
        xy.append((x, y))
        tilt = rng.normal(0.0, 0.12, 2)
        yaw = rng.uniform(-np.pi, np.pi)
        poses.append((k, T_from_xyz_rpy((x, y, z), (tilt[0], tilt[1], yaw))))
        z += float(tool.mesh.extents[2]) + 0.02 + 0.03 * _footprint_radius(tool)
    return poses


def _stones(
    rng: np.random.Generator, cfg: SceneConfig, n: int, base_seed: int
) -> tuple[SceneObject, ...]:
    cx, cy = cfg.workspace_centre_m
    sx, sy = cfg.workspace_size_m
    out = []
    for i in range(n):
        size = float(rng.uniform(0.03, 0.07))
        x = cx + rng.uniform(-sx / 2 - 0.08, sx / 2 + 0.08)
        y = cy + rng.uniform(-sy / 2 - 0.08, sy / 2 + 0.08)
        if cfg.tray_inner_xy_m is not None:  # inside the walls (the same draws)
            x0, x1, y0, y1 = cfg.tray_inner_xy_m
            keep = size / 2 + TRAY_CLEARANCE_M
            x = float(np.clip(x, x0 + keep, x1 - keep))
            y = float(np.clip(y, y0 + keep, y1 - keep))
        T = T_from_xyz_rpy((x, y, cfg.ground_z_m + size * 0.6), rng.uniform(-np.pi, np.pi, 3))
        out.append(
            SceneObject(
                instance_id=STONE_INSTANCE_BASE + i,
                kind=ObjectKind.STONE,
                class_name="stone",
                class_id=-1,
                seed=base_seed * 1000 + i,
                T_base_obj=_ro(T),
                specular=0.1,
                size_m=size,
            )
        )
    return tuple(out)


CLUTTER_KINDS = ("twig", "bolt", "scrap")


def _box_around(pts: NDArray[np.float64], margin_m: float) -> NDArray[np.float64]:
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def _clutter(
    rng: np.random.Generator,
    cfg: SceneConfig,
    n: int,
    ids: tuple[int, int],  # (first instance id, seed base)
    keep_clear: list[NDArray[np.float64]],
) -> tuple[SceneObject, ...]:
    """Twigs, bolts and scraps on the bed, kept off ``keep_clear`` (the tools' footprints)."""
    cx, cy = cfg.workspace_centre_m
    sx, sy = cfg.workspace_size_m
    out = []
    for i in range(n):
        kind = CLUTTER_KINDS[int(rng.integers(len(CLUTTER_KINDS)))]
        for _ in range(50):
            x = cx + rng.uniform(-sx / 2, sx / 2)
            y = cy + rng.uniform(-sy / 2, sy / 2)
            square = _box_around(np.array([[x, y]]), 0.11)
            if all(footprint_gap_m(square, fp) > 0.0 for fp in keep_clear):
                break
        else:
            continue  # no free spot: fewer clutter pieces
        T = T_from_xyz_rpy((x, y, cfg.ground_z_m + 0.015), (0.0, 0.0, rng.uniform(-np.pi, np.pi)))
        shine = 0.3 if kind == "bolt" else 0.05
        out.append(SceneObject(ids[0] + i, ObjectKind.CLUTTER, kind, -1, ids[1] + i, _ro(T), shine))
    return tuple(out)


def _distractors(
    rng: np.random.Generator, cfg: SceneConfig, seed: int, keep_clear: list[NDArray[np.float64]]
) -> tuple[SceneObject, ...]:
    stones = _stones(rng, cfg, int(rng.integers(cfg.stones[0], cfg.stones[1] + 1)), seed)
    n_clutter = int(rng.integers(cfg.clutter[0], cfg.clutter[1] + 1))
    ids = (STONE_INSTANCE_BASE + len(stones), seed * 1000 + 500)
    return stones + _clutter(rng, cfg, n_clutter, ids, keep_clear)


def generate_scene(
    cell: str,
    scenario: Scenario | str,
    seed: int,
    config: SceneConfig | None = None,
    *,
    ballast: Ballast | None = None,
    lighting: Lighting | None = None,
    log_factory: LogFactory | None = None,
    draw: int = 0,
) -> SceneSpec:
    """The scene spec of ``cell`` ("tools" or "logs"), ``scenario`` and ``seed``.

    Ballast and lighting are drawn from the seed unless given. For logs, scenario A lays
    them apart and B touching. ``log_factory(seed)`` makes logs (default:
    ``drivers.sim.logs.generate_log``). ``draw`` > 0 is the seed's next scene, drawn
    when the last one's drop left a tool off the bed (``tools_off_bed``); draw 0 is the
    seed's scene as it always was.
    """
    cfg = config if config is not None else default_config(cell)
    sc = Scenario(scenario) if isinstance(scenario, str) else scenario
    key = [int(seed) & 0xFFFFFFFF, 4242, 0 if cell == "tools" else 1]
    rng = np.random.default_rng([*key, int(draw)] if draw else key)
    drawn_ballast = list(Ballast)[int(rng.integers(len(Ballast)))]
    if ballast is not None:
        ballast_c = ballast
    else:  # the log infeed is a floor, not ballast
        ballast_c = drawn_ballast if cell == "tools" else Ballast.DRY
    light_c = lighting if lighting is not None else list(Lighting)[int(rng.integers(len(Lighting)))]
    T_base_cam = _camera_pose(cfg, rng)
    az = rng.uniform(-np.pi, np.pi)
    el = rng.uniform(np.deg2rad(35), np.deg2rad(70))
    light_dir = (float(np.cos(el) * np.cos(az)), float(np.cos(el) * np.sin(az)), float(np.sin(el)))
    objects: list[SceneObject] = []
    touching = False
    if cell == "tools":
        lo, hi = cfg.tools_a if sc is Scenario.A else cfg.tools_b
        n = int(rng.integers(lo, hi + 1))
        names = [CLASS_NAMES[int(rng.integers(len(CLASS_NAMES)))] for _ in range(n)]
        seeds = [int(rng.integers(0, 2**31 - 1)) for _ in range(n)]
        tools = [_tool(c, s) for c, s in zip(names, seeds, strict=True)]
        place = _place_tools_a if sc is Scenario.A else _place_tools_b
        for n_placed, (k, T) in enumerate(place(rng, cfg, tools)):
            tool = tools[k]
            objects.append(
                SceneObject(
                    n_placed + 1,
                    ObjectKind.TOOL,
                    tool.class_name,
                    tool.class_id,
                    tool.seed,
                    _ro(T),
                    tool.specular,
                )
            )
        clear = [footprint_corners(_tool(o.class_name, o.seed), o.T_base_obj) for o in objects]
        if sc is Scenario.B and clear:  # one box around the whole pile
            clear = [_box_around(np.concatenate(clear), 0.05)]
        distractors = _distractors(rng, cfg, seed, clear)
    elif cell == "logs":
        factory = log_factory if log_factory is not None else _default_log_factory
        touching = sc is Scenario.B
        n = int(rng.integers(cfg.logs[0], cfg.logs[1] + 1))
        seeds = [int(rng.integers(0, 2**31 - 1)) for _ in range(n)]
        meshes = [factory(s).mesh for s in seeds]
        bins = np.arange(-2.0, 2.0 + 1e-9, 0.05)  # along base y, across which logs meet
        prev_max = np.full(len(bins) + 1, -np.inf)
        placed: list[tuple[int, NDArray[np.float64]]] = []
        for i, m in enumerate(meshes):
            yaw = np.pi / 2 + rng.normal(0.0, np.deg2rad(2.0))
            T = T_from_xyz_rpy((0.0, 0.0, 0.0), (0.0, 0.0, yaw))
            ev = np.asarray(m.vertices)[np.asarray(m.edges_unique)[::4]]
            t = np.linspace(0.0, 1.0, 16)[:, None, None]  # points along long edges too
            w = (ev[None, :, 0] * (1 - t) + ev[None, :, 1] * t).reshape(-1, 3) @ T[:3, :3].T
            ty = cfg.workspace_centre_m[1] - (w[:, 1].min() + w[:, 1].max()) / 2
            b = np.digitize(w[:, 1] + ty, bins)
            new_min = np.full(len(bins) + 1, np.inf)
            np.minimum.at(new_min, b, w[:, 0])
            if i == 0:
                tx = -float(w[:, 0].min())
            else:
                gap = 0.002 if touching else float(rng.uniform(0.08, 0.35))
                reach = prev_max - new_min
                reach = reach[np.isfinite(reach)]
                base = float(reach.max()) if reach.size else float(prev_max.max() - w[:, 0].min())
                tx = base + gap
            np.maximum.at(prev_max, b, w[:, 0] + tx)
            T[:3, 3] = (tx, ty, cfg.ground_z_m - float(m.bounds[0][2]) + 0.003)
            placed.append((i, T))
        shift = cfg.workspace_centre_m[0] - float(prev_max[np.isfinite(prev_max)].max()) / 2
        for i, T in placed:
            T[0, 3] += shift
            objects.append(
                SceneObject(i + 1, ObjectKind.LOG, "log", LOG_CLASS_ID, seeds[i], _ro(T), 0.05)
            )
        distractors = _distractors(rng, cfg, seed, [])
    else:
        raise ValueError(f"unknown cell {cell!r}; expected 'tools' or 'logs'")
    spec = SceneSpec(
        cell=cell,
        scenario=sc,
        seed=int(seed),
        objects=tuple(objects),
        distractors=distractors,
        ballast=ballast_c,
        lighting=light_c,
        T_base_cam=_ro(T_base_cam),
        light_dir_base=light_dir,
        ground_z_m=cfg.ground_z_m,
        ground_size_m=cfg.ground_size_m,
        ground_centre_m=cfg.workspace_centre_m,
        settle_steps=cfg.settle_steps,
        ground_friction=cfg.ground_friction,
        logs_touching=touching,
        extras={"draw": int(draw)} if draw else {},
    )
    log.debug("scene_generated", cell=cell, scenario=sc.value, seed=seed, n_objects=len(objects))
    return spec


def with_conditions(spec: SceneSpec, ballast: Ballast, lighting: Lighting) -> SceneSpec:
    """The same scene under other ballast and lighting conditions."""
    return replace(spec, ballast=ballast, lighting=lighting)


# --- loading into pybullet -------------------------------------------------------------


class _BoundClient:
    """A pybullet module bound to one physics client id (like ``BulletClient``)."""

    def __init__(self, client_id: int) -> None:
        import pybullet

        self._pb = pybullet
        self._cid = client_id

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._pb, name)
        if callable(attr) and not isinstance(attr, type):
            return functools.partial(attr, physicsClientId=self._cid)
        return attr


def as_client(client_or_id: Any) -> Any:
    """A ``BulletClient``-like object from a client or a raw pybullet client id."""
    if isinstance(client_or_id, int):
        return _BoundClient(client_or_id)
    return client_or_id


def _quat(R: NDArray[np.float64]) -> list[float]:
    return [float(v) for v in Rotation.from_matrix(R).as_quat()]


def _reset_pose(
    c: Any, body: int, T_base_obj: NDArray[np.float64], com: NDArray[np.float64]
) -> None:
    p = T_base_obj[:3, :3] @ com + T_base_obj[:3, 3]
    c.resetBasePositionAndOrientation(body, p.tolist(), _quat(T_base_obj[:3, :3]))


def _add_ground(c: Any, spec: SceneSpec) -> int:
    import pybullet as pb

    s = spec.ground_size_m / 2
    z = spec.ground_z_m
    gx, gy = spec.ground_centre_m
    zv = z + 0.0005  # above a world's own bed top at the same height (no z-fighting)
    verts = [[gx - s, gy - s, zv], [gx + s, gy - s, zv], [gx + s, gy + s, zv], [gx - s, gy + s, zv]]
    tiles = spec.ground_size_m / 1.2  # one texture tile per 1.2 m
    uvs = [[0, 0], [tiles, 0], [tiles, tiles], [0, tiles]]
    vis = c.createVisualShape(
        pb.GEOM_MESH, vertices=verts, indices=[0, 1, 2, 0, 2, 3], uvs=uvs, normals=[[0, 0, 1]] * 4
    )
    col = c.createCollisionShape(
        pb.GEOM_BOX, halfExtents=[s, s, 0.05], collisionFramePosition=[gx, gy, z - 0.05]
    )
    body = int(c.createMultiBody(0.0, col, vis, [0.0, 0.0, 0.0]))
    c.changeDynamics(body, -1, lateralFriction=spec.ground_friction, restitution=0.0)
    if spec.cell == "tools":
        textures.apply_texture(c, body, textures.ballast_texture(spec.ballast, spec.seed))
    else:
        c.changeVisualShape(body, -1, rgbaColor=[0.46, 0.45, 0.43, 1.0])
    return body


def _tool_body(c: Any, tool: GeneratedTool, T: NDArray[np.float64]) -> int:
    import pybullet as pb

    types, half, radii, lengths, pos, orn, rgba = [], [], [], [], [], [], []
    for part in tool.parts:
        box = part.kind.value == "box"
        types.append(pb.GEOM_BOX if box else pb.GEOM_CYLINDER)
        half.append([v / 2 for v in part.size_m] if box else [0.0, 0.0, 0.0])
        radii.append(0.0 if box else part.size_m[0])
        lengths.append(0.0 if box else part.size_m[2])
        pos.append(part.T_tool_part[:3, 3].tolist())
        orn.append(_quat(part.T_tool_part[:3, :3]))
        rgba.append([*part.colour_rgb, 1.0])
    col = c.createCollisionShapeArray(
        types,
        radii=radii,
        halfExtents=half,
        lengths=lengths,
        collisionFramePositions=pos,
        collisionFrameOrientations=orn,
    )
    vis = c.createVisualShapeArray(
        types,
        radii=radii,
        halfExtents=half,
        lengths=lengths,
        rgbaColors=rgba,
        visualFramePositions=pos,
        visualFrameOrientations=orn,
    )
    com = np.asarray(tool.com_m)
    body = int(
        c.createMultiBody(tool.mass_kg, col, vis, [0, 0, 0], baseInertialFramePosition=com.tolist())
    )
    c.changeDynamics(
        body,
        -1,
        lateralFriction=tool.friction,
        spinningFriction=0.002,
        rollingFriction=0.0005,
        restitution=0.0,
    )
    _reset_pose(c, body, T, com)
    return body


def _mesh_visual(c: Any, mesh: trimesh.Trimesh, rgb: tuple[float, float, float]) -> int:
    import pybullet as pb

    return int(
        c.createVisualShape(
            pb.GEOM_MESH,
            vertices=mesh.vertices.tolist(),
            indices=mesh.faces.ravel().astype(int).tolist(),
            normals=mesh.vertex_normals.tolist(),
            rgbaColor=[*rgb, 1.0],
        )
    )


def stone_mesh(obj: SceneObject) -> trimesh.Trimesh:
    """The convex stone of a distractor, regenerated from its seed (object frame)."""
    rng = np.random.default_rng([obj.seed & 0xFFFFFFFF, 5150])
    pts = rng.normal(0.0, 1.0, (24, 3)) * np.array([1.0, 0.8, 0.55])
    pts *= obj.size_m / 2 / np.max(np.linalg.norm(pts, axis=1))
    hull: trimesh.Trimesh = trimesh.convex.convex_hull(pts)
    return hull


def _stone_body(c: Any, obj: SceneObject, wet: bool) -> int:
    import pybullet as pb

    mesh = stone_mesh(obj)
    rng = np.random.default_rng([obj.seed & 0xFFFFFFFF, 5151])
    g = float(rng.uniform(0.35, 0.6)) * (textures.WET_ALBEDO_SCALE if wet else 1.0)
    vis = _mesh_visual(c, mesh, (g, g * 0.98, g * 0.95))
    col = c.createCollisionShape(pb.GEOM_MESH, vertices=mesh.vertices.tolist())
    mass = float(mesh.volume) * 2600.0
    com = np.asarray(mesh.center_mass)
    body = int(c.createMultiBody(mass, col, vis, [0, 0, 0], baseInertialFramePosition=com.tolist()))
    c.changeDynamics(body, -1, lateralFriction=0.9, restitution=0.0, rollingFriction=0.01)
    _reset_pose(c, body, np.asarray(obj.T_base_obj), com)
    return body


def _clutter_body(c: Any, obj: SceneObject, wet: bool) -> int:
    """A twig (brown stick), a bolt (rusty steel) or a scrap (thin coloured sheet)."""
    import pybullet as pb

    rng = np.random.default_rng([obj.seed & 0xFFFFFFFF, 5152])
    dim = 0.6 if wet else 1.0
    kw: dict[str, Any]
    if obj.class_name == "twig":
        r, length = float(rng.uniform(0.003, 0.008)), float(rng.uniform(0.08, 0.22))
        rgb = np.array([0.36, 0.25, 0.15]) * rng.uniform(0.7, 1.2)
        shape, kw, density = pb.GEOM_CYLINDER, {"radius": r, "length": length}, 600.0
        orn, vol = (
            _quat(T_from_xyz_rpy((0, 0, 0), (0, np.pi / 2, 0))[:3, :3]),
            np.pi * r * r * length,
        )
    elif obj.class_name == "bolt":
        r, length = float(rng.uniform(0.007, 0.012)), float(rng.uniform(0.04, 0.09))
        rgb = np.array([0.45, 0.30, 0.20]) * rng.uniform(0.8, 1.1)
        shape, kw, density = pb.GEOM_CYLINDER, {"radius": r, "length": length}, 7850.0
        orn, vol = (
            _quat(T_from_xyz_rpy((0, 0, 0), (0, np.pi / 2, 0))[:3, :3]),
            np.pi * r * r * length,
        )
    else:
        half = [float(rng.uniform(0.025, 0.06)), float(rng.uniform(0.02, 0.05)), 0.0008]
        rgb = rng.uniform(0.2, 0.95, 3)
        shape, kw, density = pb.GEOM_BOX, {"halfExtents": half}, 900.0
        orn, vol = [0.0, 0.0, 0.0, 1.0], 8.0 * half[0] * half[1] * half[2]
    col_kw = {("height" if k == "length" else k): v for k, v in kw.items()}  # pybullet's names
    col = c.createCollisionShape(shape, collisionFrameOrientation=orn, **col_kw)
    vis = c.createVisualShape(
        shape, visualFrameOrientation=orn, rgbaColor=[*np.clip(rgb * dim, 0, 1).tolist(), 1.0], **kw
    )
    body = int(c.createMultiBody(float(vol) * density, col, vis, [0, 0, 0]))
    c.changeDynamics(body, -1, lateralFriction=0.8, restitution=0.0, rollingFriction=0.01)
    _reset_pose(c, body, np.asarray(obj.T_base_obj), np.zeros(3))
    return body


def _slab_points(
    v: NDArray[np.float64], edges_v: NDArray[np.float64], a: float, b: float
) -> NDArray[np.float64]:
    """Mesh points in the slab a <= x <= b: vertices inside and edge crossings of its planes."""
    pts = [v[(v[:, 0] >= a) & (v[:, 0] <= b)]]
    p0, p1 = edges_v[:, 0], edges_v[:, 1]
    for x in (a, b):
        cross = (p0[:, 0] - x) * (p1[:, 0] - x) < 0
        q0, q1 = p0[cross], p1[cross]
        t = (x - q0[:, 0]) / (q1[:, 0] - q0[:, 0])
        pts.append(q0 + t[:, None] * (q1 - q0))
    return np.concatenate(pts)


def _log_body(c: Any, lg: LogLike, T: NDArray[np.float64], n_slices: int = 6) -> int:
    """A log as a chain of fixed convex slices (so a curved log is not its own hull)."""
    import pybullet as pb

    mesh = lg.mesh
    v = np.asarray(mesh.vertices)
    edges_v = v[np.asarray(mesh.edges_unique)]
    lo, hi = float(v[:, 0].min()), float(v[:, 0].max())
    edges = np.linspace(lo, hi, n_slices + 1)
    cols, coms, masses = [], [], []
    vol_total = 0.0
    hulls = []
    for a, b in itertools.pairwise(edges):
        hull = trimesh.convex.convex_hull(_slab_points(v, edges_v, a, b))
        hulls.append(hull)
        vol_total += float(hull.volume)
    for hull in hulls:
        cols.append(c.createCollisionShape(pb.GEOM_MESH, vertices=hull.vertices.tolist()))
        coms.append(np.asarray(hull.center_mass).tolist())
        masses.append(float(lg.mass_kg) * float(hull.volume) / vol_total)
    vis = _mesh_visual(c, mesh, (0.50, 0.38, 0.25))
    n = len(cols) - 1
    body = int(
        c.createMultiBody(
            masses[0],
            cols[0],
            vis,
            [0, 0, 0],
            baseInertialFramePosition=coms[0],
            linkMasses=masses[1:],
            linkCollisionShapeIndices=cols[1:],
            linkVisualShapeIndices=[-1] * n,
            linkPositions=[[0, 0, 0]] * n,
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=coms[1:],
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[pb.JOINT_FIXED] * n,
            linkJointAxis=[[0, 0, 1]] * n,
        )
    )
    for link in range(-1, n):
        c.changeDynamics(
            body,
            link,
            lateralFriction=0.7,
            rollingFriction=0.02,
            spinningFriction=0.05,
            restitution=0.0,
        )
    _reset_pose(c, body, T, np.asarray(coms[0]))
    return body


def body_T_obj_com(c: Any, body: int) -> NDArray[np.float64]:
    """The object-frame pose of a body's base inertial frame (pybullet reports that frame)."""
    info = c.getDynamicsInfo(body, -1)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(info[4]).as_matrix()
    T[:3, 3] = info[3]
    return T


def body_pose(c: Any, body: int) -> NDArray[np.float64]:
    """``T_base_obj`` of a body now (object frame, not its inertial frame)."""
    pos, orn = c.getBasePositionAndOrientation(body)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(orn).as_matrix()
    T[:3, 3] = pos
    return T @ np.linalg.inv(body_T_obj_com(c, body))


def settle(c: Any, bodies: Mapping[int, int], max_steps: int) -> int:
    """Step the physics until every body rests or ``max_steps`` passed; return steps taken."""
    moving = [b for i, b in bodies.items() if i != GROUND_INSTANCE_ID]
    for step in range(1, max_steps + 1):
        c.stepSimulation()
        if step % 20 == 0:
            speeds = [
                max(np.linalg.norm(lv), 0.1 * np.linalg.norm(av))
                for lv, av in (c.getBaseVelocity(b) for b in moving)
            ]
            if not speeds or max(speeds) < 2e-3:
                return step
    return max_steps


def build_scene(
    client: Any,
    spec: SceneSpec,
    *,
    add_ground: bool = True,
    settle_physics: bool = True,
    log_factory: LogFactory | None = None,
) -> dict[int, int]:
    """Load ``spec`` into a pybullet client (``BulletClient`` or client id); {instance: body}.

    With ``add_ground`` a textured ballast bed (instance 0) is added at the ground height.
    With ``settle_physics`` the drops are stepped to rest (at most ``spec.settle_steps``;
    gravity is set if the client has none). Deterministic for a fresh client.
    """
    c = as_client(client)
    bodies: dict[int, int] = {}
    if add_ground:
        bodies[GROUND_INSTANCE_ID] = _add_ground(c, spec)
    factory = log_factory if log_factory is not None else _default_log_factory
    for obj in spec.objects:
        T = np.asarray(obj.T_base_obj)
        if obj.kind is ObjectKind.TOOL:
            bodies[obj.instance_id] = _tool_body(c, _tool(obj.class_name, obj.seed), T)
        else:
            bodies[obj.instance_id] = _log_body(c, factory(obj.seed), T)
    for obj in spec.distractors:
        make = _stone_body if obj.kind is ObjectKind.STONE else _clutter_body
        bodies[obj.instance_id] = make(c, obj, spec.ballast.wet)
    steps = 0
    if settle_physics and spec.settle_steps > 0:
        gz = c.getPhysicsEngineParameters().get("gravityAccelerationZ", 0.0)
        if abs(gz) < 1e-9:
            c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(_TIME_STEP_S)
        steps = settle(c, bodies, spec.settle_steps)
    log.debug("scene_built", n_bodies=len(bodies), settle_steps=steps, seed=spec.seed)
    return bodies


def rest_poses(client: Any, bodies: Mapping[int, int]) -> dict[int, NDArray[np.float64]]:
    """``T_base_obj`` now of every non-ground instance of a built scene."""
    c = as_client(client)
    return {i: body_pose(c, b) for i, b in bodies.items() if i != GROUND_INSTANCE_ID}


# A settled tool's centre may lie this far outside the bed's drop area (scenario A keeps
# whole footprints within it).
BED_MARGIN_M = 0.05
SCENE_DRAWS_MAX = 8


def tools_off_bed(
    cfg: SceneConfig, spec: SceneSpec, poses: Mapping[int, NDArray[np.float64]]
) -> tuple[int, ...]:
    """The tools of a settled scene that came to rest off the bed: centre outside the
    drop area grown by ``BED_MARGIN_M``, or under the ground (off its edge). A heap's
    drop can throw a tool onto the robot's table or out of the camera's view (B47 scene
    18301: a screwdriver at x 0.06 m, beside the arm's base), where a real cell's bed
    tray would have kept it; such a scene is not a scene of tools on the bed. With a tray
    (``SceneConfig.tray_inner_xy_m``), a centre outside its walls is off too (a tool that
    came to rest on a wall's top)."""
    cx, cy = cfg.workspace_centre_m
    hx = cfg.workspace_size_m[0] / 2 + BED_MARGIN_M
    hy = cfg.workspace_size_m[1] / 2 + BED_MARGIN_M
    off = []
    for o in spec.objects:
        T = poses.get(o.instance_id)
        if o.kind is not ObjectKind.TOOL or T is None:
            continue
        x, y, z = (float(v) for v in np.asarray(T)[:3, 3])
        if (
            abs(x - cx) > hx
            or abs(y - cy) > hy
            or z < cfg.ground_z_m - 0.05
            or not _inside_tray(cfg, np.array([[x, y]]), 0.0)
        ):
            off.append(o.instance_id)
    return tuple(off)


def with_rest_poses(spec: SceneSpec, poses: Mapping[int, NDArray[np.float64]]) -> SceneSpec:
    """The spec with its objects at ``poses`` and no settling: rebuilds without physics."""

    def moved(o: SceneObject) -> SceneObject:
        return replace(o, T_base_obj=_ro(poses[o.instance_id])) if o.instance_id in poses else o

    return replace(
        spec,
        objects=tuple(moved(o) for o in spec.objects),
        distractors=tuple(moved(o) for o in spec.distractors),
        settle_steps=0,
    )


def class_of_instance(spec: SceneSpec) -> dict[int, int]:
    """Class id per target instance (tools: CLASS_IDS; logs: LOG_CLASS_ID)."""
    return {o.instance_id: o.class_id for o in spec.objects}


__all__ = [
    "BED_MARGIN_M",
    "CLASS_IDS",
    "GROUND_INSTANCE_ID",
    "SCENE_DRAWS_MAX",
    "STONE_INSTANCE_BASE",
    "Ballast",
    "Lighting",
    "ObjectKind",
    "Scenario",
    "SceneConfig",
    "SceneObject",
    "SceneSpec",
    "as_client",
    "body_pose",
    "build_scene",
    "default_config",
    "generate_scene",
    "rest_poses",
    "tools_off_bed",
    "with_rest_poses",
]
