"""The log cell's localiser (paper 000): masks + measured depth + scanned mesh → targets.

``LogLocaliser``: the instance masks of a frame (rendered, or the segmenter's) and its
*measured* depth, registered against each log's scanned mesh
(``perception.localize.localize_log``) → one ``Target`` per log (key = instance id,
label = log id, ``T_base_obj = T_base_log``). Which log an instance is comes from the
catalogue (``CatalogueLog`` per instance id: the scans the cell holds; the simulated cell
fills it from its scene, ``controller.simwiring.sim_instances``); the pose comes only
from the registration. A poor fit is left out (and reported in the percept's
``detail``), except that a fit flagged only as ambiguous (a log is nearly symmetric end
to end and about its axis) is kept when it agrees with the pose an earlier, unambiguous
view gave the same log: the earlier view decided between the look-alike poses. Each
target carries, in ``seen.obstacles_base_m``, the measured points of every other
object in the frame (what the opened jaws must not come down on).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import PlanningError
from drivers.base import RGBDFrame
from perception.geometry import DepthConfig
from perception.localize import LogLocalizerConfig
from perception.registration import ModelCloud
from states.services import Seen, Target

log = structlog.get_logger()
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CatalogueLog:
    """A log the cell may see: its id, scanned mesh, species and design joints."""

    log_id: str
    scanned_mesh: Any
    species: Any
    design_joints: tuple[Any, ...]


@dataclass(frozen=True)
class LogSource:
    """One log of a catalogue: its id, where it came from, and how to build its model."""

    log_id: str
    origin: str
    build_model: Callable[[], Any] = field(repr=False, compare=False)


class LogLocaliser:
    """``CellPerception``'s log localiser: masks + depth + scanned mesh → targets."""

    def __init__(
        self,
        catalogue: Mapping[int, CatalogueLog],
        model_points: int = 6000,
        same_pose_m: float = 0.01,
        same_pose_rad: float = math.radians(3.0),
        detector: Any = None,
        min_score: float = 0.5,
        candidates_per_mask: int = 2,
        model_mask_erode_px: int = 0,
        mask_config: Any = None,
    ) -> None:
        self._catalogue = dict(catalogue)
        self._detector = detector  # None: the rendered instance masks (ground truth)
        self._min_score = min_score
        self._candidates = candidates_per_mask
        # A segmenter's mask, upsampled from its input (~2.5 image px per network px at
        # 256), bleeds onto the infeed at its edge and falls short at the ends: it is
        # made exact by depth (perception.localize.refine_log_mask), so it needs no
        # erosion beyond that.
        self._erode_model_px = model_mask_erode_px
        self._mask_cfg = mask_config
        self._n = model_points
        self._models: dict[int, ModelCloud] = {}
        self._same = (same_pose_m, same_pose_rad)
        self._decided: dict[int, FloatArray] = {}  # instance -> last unambiguous T_base_log
        self.last_detail = ""

    def _agrees(self, iid: int, T_base_log: FloatArray) -> bool:
        """True when ``T_base_log`` is the pose an unambiguous view gave ``iid`` before."""
        from common.frames import rotation_angle_rad

        T0 = self._decided.get(iid)
        if T0 is None:
            return False
        d = float(np.linalg.norm(T_base_log[:3, 3] - T0[:3, 3]))
        a = rotation_angle_rad(T_base_log[:3, :3], T0[:3, :3])
        return d <= self._same[0] and a <= self._same[1]

    def _model(self, iid: int) -> ModelCloud:
        if iid not in self._models:
            self._models[iid] = ModelCloud.from_mesh(
                self._catalogue[iid].scanned_mesh, self._n, seed=iid
            )
        return self._models[iid]

    def __call__(self, frame: RGBDFrame, T_base_cam: FloatArray) -> tuple[list[Target], str]:
        """Targets of the well-fitted logs and a note of the poor fits ("" when none)."""
        from perception.geometry import DepthConfig, masked_point_cloud
        from perception.localize import localize_log
        from perception.registration import RegistrationReason

        if self._detector is not None:
            masks, located, unknown = self._identify(frame, T_base_cam)
        else:
            inst = frame.instance_mask
            if inst is None:
                raise PlanningError("log perception needs a camera that renders instance masks")
            masks = {int(v): inst == v for v in np.unique(inst) if int(v) > 0}
            located, unknown = {}, []
        seen = sorted(masks)
        clouds = {
            iid: masked_point_cloud(frame.depth_m, masks[iid], frame.intrinsics, T_base_cam,
                                    DepthConfig(erode_px=0), block_px=4).points_base_m
            for iid in seen
        }  # fmt: skip
        targets, poor = [], list(unknown)
        for iid in (i for i in seen if i in self._catalogue):
            entry = self._catalogue[iid]
            loc = located.get(iid) or localize_log(
                masks[iid], frame.depth_m, frame.intrinsics, T_base_cam, self._model(iid),
                entry.log_id, self._loc_cfg(),
            )  # fmt: skip
            T_base_log = np.asarray(loc.T_base_log, dtype=np.float64)
            if loc.quality_ok:
                self._decided[iid] = T_base_log
            elif not (loc.reason == RegistrationReason.AMBIGUOUS and self._agrees(iid, T_base_log)):
                poor.append(f"{entry.log_id}: {loc.reason}")
                continue
            ext = self._model(iid).extent_m
            others = [c for j, c in clouds.items() if j != iid]
            obstacles = np.concatenate(others) if others else np.zeros((0, 3))
            obstacles.setflags(write=False)
            targets.append(
                Target(
                    key=str(iid),
                    label=entry.log_id,
                    score=float(loc.fitness),
                    T_base_obj=T_base_log,
                    extent_m=(float(ext[0]), float(ext[1]), float(ext[2])),
                    seen=Seen(
                        obstacles_base_m=obstacles,
                        fit_rmse_m=float(loc.rmse_m),
                        pose_from_earlier_view=not loc.quality_ok,
                    ),
                )
            )
        self.last_detail = "; ".join(poor)
        return targets, self.last_detail

    def _loc_cfg(self) -> LogLocalizerConfig:
        if self._detector is None:
            return LogLocalizerConfig()
        return LogLocalizerConfig(depth=DepthConfig(erode_px=self._erode_model_px))

    def _identify(
        self, frame: RGBDFrame, T_base_cam: FloatArray
    ) -> tuple[dict[int, NDArray[np.bool_]], dict[int, Any], list[str]]:
        """The segmenter's masks, each named by registration: which scanned log of the
        catalogue fits it best (paper 000 scans every log before fabrication, so the cell
        knows which logs lie on the infeed). Candidates are tried in the order of how
        well their length matches the mask's visible length, ``candidates_per_mask`` of
        them; a mask no candidate fits is left out and said so. Each mask is first made
        exact by depth (``refine_log_mask``: the raised log under it, not the infeed)."""
        from perception.geometry import DepthConfig, base_z_map, masked_point_cloud
        from perception.localize import localize_log, refine_log_mask

        dets = [d for d in self._detector.detect(frame.rgb)
                if d.mask is not None and d.score >= self._min_score]  # fmt: skip
        masks: dict[int, NDArray[np.bool_]] = {}
        located: dict[int, Any] = {}
        unknown: list[str] = []
        free = set(self._catalogue)
        z_base = base_z_map(frame.depth_m, frame.intrinsics, T_base_cam)
        for k, d in enumerate(sorted(dets, key=lambda d: -d.score)):
            mask = refine_log_mask(np.asarray(d.mask, dtype=bool), z_base, self._mask_cfg)
            pts = masked_point_cloud(frame.depth_m, mask, frame.intrinsics, T_base_cam,
                                     DepthConfig(erode_px=0), block_px=4).points_base_m  # fmt: skip
            if len(pts) < 20 or not free:
                unknown.append(f"detection {k}: {len(pts)} points, {len(free)} logs unnamed")
                continue
            xy = np.asarray(pts)[:, :2] - np.asarray(pts)[:, :2].mean(axis=0)
            axis = np.linalg.eigh(np.cov(xy.T))[1][:, -1]
            along = xy @ axis
            seen_len = float(np.percentile(along, 99) - np.percentile(along, 1))
            order = sorted(free, key=lambda i: abs(float(self._model(i).extent_m[0]) - seen_len))
            best: tuple[tuple[bool, float, float], int, Any] | None = None
            for iid in order[: self._candidates]:
                loc = localize_log(mask, frame.depth_m, frame.intrinsics, T_base_cam,
                                   self._model(iid), self._catalogue[iid].log_id,
                                   self._loc_cfg())  # fmt: skip
                rank = (bool(loc.quality_ok), float(loc.fitness), -float(loc.rmse_m))
                if best is None or rank > best[0]:
                    best = (rank, iid, loc)
            assert best is not None
            _, iid, loc = best
            free.discard(iid)
            masks[iid] = mask
            located[iid] = loc
        return masks, located, unknown
