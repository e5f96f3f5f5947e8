"""Scene files: one rendered, seeded scene written as PNGs and a ground-truth JSON.

``write_scene`` generates a scene, loads it into a fresh pybullet DIRECT client, lets it
settle, renders one frame with ``SimCamera`` and writes, under ``out_dir``:

- ``<stem>_rgb.png``: 8-bit RGB;
- ``<stem>_depth.png``: 16-bit depth in mm (0 = no value);
- ``<stem>_instance.png``: 16-bit instance ids (0 = background, stones included);
- ``<stem>_class.png``: 8-bit class id + 1 (0 = background);
- ``<stem>_scene.json``: conditions, camera intrinsics and ``T_base_cam``, and per object
  its class, rest pose ``T_base_obj``, box (xyxy px, x1/y1 exclusive), visible pixels and
  occlusion (1 − visible / unoccluded pixels; paper 001 misses most beyond 70 %).

The same arguments give byte-identical files (fixed PNG parameters, sorted JSON keys,
floats rounded). ``sim_scene_main`` backs ``cellctl sim scene``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import CellError
from drivers.sim.camera import SimCamera, SimCameraConfig, projection_matrix, view_matrix
from drivers.sim.scenes import (
    LogFactory,
    Scenario,
    SceneSpec,
    as_client,
    body_pose,
    build_scene,
    generate_scene,
)
from drivers.sim.textures import Ballast, Lighting, encode_png

log = structlog.get_logger()

JSON_DECIMALS = 6
RENDER_TIMEOUT_S = 120.0


def _round(x: Any) -> Any:
    if isinstance(x, float):
        r = round(x, JSON_DECIMALS)
        return 0.0 if r == 0 else r  # no "-0.0"
    if isinstance(x, dict):
        return {str(k): _round(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_round(v) for v in x]
    if isinstance(x, np.ndarray):
        return _round(x.tolist())
    if isinstance(x, np.floating):
        return _round(float(x))
    if isinstance(x, np.integer):
        return int(x)
    return x


def boxes_from_mask(instance_mask: NDArray[np.int32]) -> dict[int, tuple[int, int, int, int, int]]:
    """{instance: (x0, y0, x1, y1, n_px)} of every instance > 0; x1, y1 exclusive."""
    out: dict[int, tuple[int, int, int, int, int]] = {}
    for iid in np.unique(instance_mask):
        if iid <= 0:
            continue
        ys, xs = np.nonzero(instance_mask == iid)
        out[int(iid)] = (
            int(xs.min()),
            int(ys.min()),
            int(xs.max()) + 1,
            int(ys.max()) + 1,
            int(xs.size),
        )
    return out


def scene_stem(cell: str, scenario: str, seed: int) -> str:
    """File-name stem of a scene."""
    return f"{cell}_{scenario}_{seed:06d}"


def unoccluded_pixels(
    client: int, cam: SimCamera, bodies: dict[int, int], instance_ids: list[int]
) -> dict[int, int]:
    """Pixels each instance would cover with nothing in front of it (the ground stays)."""
    import pybullet as pb

    c = as_client(client)
    K = cam.intrinsics()
    view = view_matrix(cam.pose())
    proj = projection_matrix(K, SimCameraConfig().near_m, SimCameraConfig().far_m)
    others = [b for i, b in bodies.items() if i != 0]
    saved = {b: c.getBasePositionAndOrientation(b) for b in others}
    out: dict[int, int] = {}
    try:
        for k, b in enumerate(others):  # park everything far below the bed
            c.resetBasePositionAndOrientation(b, [0.0, 100.0 * (k + 1), -50.0], [0, 0, 0, 1])
        for iid in instance_ids:
            b = bodies[iid]
            c.resetBasePositionAndOrientation(b, *saved[b])
            seg = c.getCameraImage(
                K.width_px, K.height_px, view, proj, shadow=0, renderer=pb.ER_TINY_RENDERER
            )[4]
            out[iid] = int((np.asarray(seg).reshape(K.height_px, K.width_px) == b).sum())
            c.resetBasePositionAndOrientation(b, [0.0, -100.0, -50.0], [0, 0, 0, 1])
    finally:
        for b, (pos, orn) in saved.items():
            c.resetBasePositionAndOrientation(b, pos, orn)
    return out


def render_scene(
    spec: SceneSpec,
    resolution: tuple[int, int] = (640, 480),
    log_factory: LogFactory | None = None,
) -> tuple[Any, dict[int, NDArray[np.float64]], dict[int, int]]:
    """Build ``spec`` in a fresh DIRECT client, render one frame.

    Returns the frame, the rest poses {instance: T_base_obj} and the unoccluded pixel count
    of each target instance.
    """
    import pybullet as pb

    client = int(pb.connect(pb.DIRECT))
    try:
        bodies = build_scene(client, spec, log_factory=log_factory)
        cfg = SimCameraConfig(width_px=resolution[0], height_px=resolution[1], seed=spec.seed)
        cam = SimCamera(cfg, client, spec, bodies, clock=lambda: 0.0)
        cam.connect(timeout_s=1.0)
        frame = cam.capture(timeout_s=RENDER_TIMEOUT_S)
        poses = {iid: body_pose(as_client(client), b) for iid, b in bodies.items() if iid > 0}
        full = unoccluded_pixels(client, cam, bodies, [o.instance_id for o in spec.objects])
        cam.close()
    finally:
        pb.disconnect(physicsClientId=client)
    return frame, poses, full


def write_scene(
    cell: str,
    scenario: str,
    seed: int,
    out_dir: Path,
    resolution: tuple[int, int] = (640, 480),
    *,
    ballast: Ballast | None = None,
    lighting: Lighting | None = None,
    log_factory: LogFactory | None = None,
) -> list[Path]:
    """Render scene (cell, scenario, seed) and write its five files; return their paths."""
    spec = generate_scene(
        cell, Scenario(scenario), seed, ballast=ballast, lighting=lighting, log_factory=log_factory
    )
    frame, poses, full_px = render_scene(spec, resolution, log_factory)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = scene_stem(cell, scenario, seed)
    depth_mm = np.clip(np.round(frame.depth_m * 1000.0), 0, 65535).astype(np.uint16)
    images: dict[str, NDArray[Any]] = {
        "rgb": frame.rgb,
        "depth": depth_mm,
        "instance": frame.instance_mask.astype(np.uint16),
        "class": np.asarray(frame.extras["class_mask"], dtype=np.uint8),
    }
    boxes = boxes_from_mask(frame.instance_mask)
    K = frame.intrinsics
    objects = []
    for obj in (*spec.objects, *spec.distractors):
        box = boxes.get(obj.instance_id)
        entry: dict[str, Any] = {
            "instance_id": obj.instance_id,
            "kind": obj.kind.value,
            "class_name": obj.class_name,
            "class_id": obj.class_id,
            "seed": obj.seed,
            "T_base_obj": poses[obj.instance_id],
        }
        if obj.kind.is_target:
            entry["box_xyxy_px"] = list(box[:4]) if box is not None else None
            visible = box[4] if box is not None else 0
            entry["visible_px"] = visible
            entry["unoccluded_px"] = full_px.get(obj.instance_id, 0)
            entry["occlusion"] = (
                1.0 - min(visible / entry["unoccluded_px"], 1.0) if entry["unoccluded_px"] else None
            )
        objects.append(entry)
    doc = {
        "cell": spec.cell,
        "scenario": spec.scenario.value,
        "seed": spec.seed,
        "ballast": spec.ballast.value,
        "lighting": spec.lighting.value,
        "depth_scale_m_per_unit": 0.001,
        "class_mask_offset": 1,
        "intrinsics": {
            "width_px": K.width_px,
            "height_px": K.height_px,
            "fx_px": K.fx_px,
            "fy_px": K.fy_px,
            "cx_px": K.cx_px,
            "cy_px": K.cy_px,
            "distortion": list(K.distortion),
        },
        "T_base_cam": np.asarray(frame.extras["T_base_cam"]),
        "objects": objects,
        "files": {k: f"{stem}_{k}.png" for k in images},
    }
    paths = []
    for key, img in images.items():
        path = out_dir / f"{stem}_{key}.png"
        path.write_bytes(encode_png(img))
        paths.append(path)
    jpath = out_dir / f"{stem}_scene.json"
    jpath.write_text(json.dumps(_round(doc), sort_keys=True, indent=1) + "\n", encoding="utf-8")
    paths.append(jpath)
    log.info(
        "scene_written",
        cell=cell,
        scenario=scenario,
        seed=seed,
        n_files=len(paths),
        out_dir=str(out_dir),
    )
    return paths


def sim_scene_main(
    cell: str,
    scenario: str,
    seed: int,
    out: Path | str,
    resolution: tuple[int, int] = (640, 480),
) -> int:
    """``cellctl sim scene``: write one scene, print its paths; 0 on success, 2 on bad input."""
    if cell not in ("tools", "logs"):
        print(f"error: --cell must be 'tools' or 'logs', not {cell!r}", file=sys.stderr)
        return 2
    if scenario not in ("A", "B"):
        print(f"error: --scenario must be 'A' or 'B', not {scenario!r}", file=sys.stderr)
        return 2
    try:
        paths = write_scene(cell, scenario, int(seed), Path(out), resolution)
    except (CellError, ValueError, OSError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0
