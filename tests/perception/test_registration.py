"""Tests of perception.registration: partial-view log registration and its quality gate."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from common.errors import PerceptionError
from drivers.sim.logs import generate_log
from perception.registration import (
    ModelCloud,
    RegistrationConfig,
    register,
    rotation_angle_rad,
)

CAMERA_M = np.array([1.6, 0.0, 2.2])


def top_view(
    mesh: trimesh.Trimesh, T: NDArray[np.float64], noise_m: float, seed: int
) -> NDArray[np.float64]:
    """Points of the posed mesh that face a camera 2.2 m above, with noise (a partial view)."""
    rng = np.random.default_rng(seed)
    pts, face = trimesh.sample.sample_surface_even(mesh, 40000, seed=seed)
    p = np.asarray(pts) @ T[:3, :3].T + T[:3, 3]
    n = np.asarray(mesh.face_normals)[face] @ T[:3, :3].T
    ray = CAMERA_M - p
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    seen = np.einsum("ij,ij->i", n, ray) > 0.3
    out: NDArray[np.float64] = p[seen] + rng.normal(0.0, noise_m, (int(seen.sum()), 3))
    return out


def lying_pose(mesh: trimesh.Trimesh, roll: float, yaw: float) -> NDArray[np.float64]:
    """A pose lying on the floor below the camera, turned by ``roll`` and headed ``yaw``."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xz", [roll, yaw]).as_matrix()
    v = np.asarray(mesh.vertices) @ T[:3, :3].T
    T[:3, 3] = [1.6 - v[:, 0].mean(), -v[:, 1].mean(), -v[:, 2].min()]
    return T


def errors(
    T_est: NDArray[np.float64], T_true: NDArray[np.float64], mid: NDArray[np.float64]
) -> tuple[float, float]:
    """Rotation error (deg) and translation error at ``mid`` (m)."""
    rot = float(np.degrees(rotation_angle_rad(T_est[:3, :3], T_true[:3, :3])))
    p_e = T_est[:3, :3] @ mid + T_est[:3, 3]
    p_t = T_true[:3, :3] @ mid + T_true[:3, 3]
    return rot, float(np.linalg.norm(p_e - p_t))


@pytest.mark.parametrize(("seed", "roll", "yaw"), [(3, 0.4, 2.0), (7, 2.9, -0.8), (11, 4.5, 0.3)])
@pytest.mark.parametrize("method", ["point_to_plane", "point_to_point"])
def test_register_recovers_pose_from_top_view(
    seed: int, roll: float, yaw: float, method: str
) -> None:
    """The scan registered to a noisy top view of the true log recovers its pose."""
    lg = generate_log(seed)
    T_true = lying_pose(lg.mesh, roll, yaw)
    scene = top_view(lg.mesh, T_true, 0.002, seed)
    model = ModelCloud.from_mesh(lg.scanned_mesh, 15000, seed=seed)
    res = register(model, scene, RegistrationConfig(method=method), view_origin_m=CAMERA_M)  # type: ignore[arg-type]
    rot, tr = errors(np.asarray(res.T_scene_model), T_true, lg.scanned_mesh.vertices.mean(axis=0))
    assert res.quality_ok, res.reason
    assert rot < 2.0
    assert tr < 0.005
    assert res.fitness > 0.95


def test_symmetric_cylinder_is_flagged_ambiguous() -> None:
    """A plain cylinder has no way to fix its turn: the result says so instead of guessing."""
    mesh = trimesh.creation.cylinder(radius=0.05, height=1.0, sections=96)
    R = np.eye(4)
    R[:3, :3] = Rotation.from_euler("y", np.pi / 2).as_matrix()
    mesh.apply_transform(R)  # axis along x
    mesh = mesh.subdivide_to_size(0.01)
    T_true = lying_pose(mesh, 1.0, 0.5)
    scene = top_view(mesh, T_true, 0.002, 0)
    res = register(ModelCloud.from_mesh(mesh, 15000), scene, view_origin_m=CAMERA_M)
    assert not res.quality_ok
    assert res.reason == "ambiguous_symmetry"
    assert res.margin < RegistrationConfig().min_margin


def test_wrong_log_is_flagged() -> None:
    """Another log's scan (shorter or longer than the one seen) fails the quality gate."""
    seen, other = generate_log(5), generate_log(6)
    T_true = lying_pose(seen.mesh, 0.7, 1.1)
    scene = top_view(seen.mesh, T_true, 0.002, 5)
    res = register(ModelCloud.from_mesh(other.scanned_mesh, 15000), scene, view_origin_m=CAMERA_M)
    assert not res.quality_ok
    assert res.reason == "scene_shorter_than_model"  # log 6 is 11 cm longer than log 5
    swapped = register(
        ModelCloud.from_mesh(seen.scanned_mesh, 15000),
        top_view(other.mesh, lying_pose(other.mesh, 0.7, 1.1), 0.002, 6),
        view_origin_m=CAMERA_M,
    )
    assert not swapped.quality_ok
    assert swapped.reason == "scene_longer_than_model"


def test_too_few_points_and_bad_input() -> None:
    """A handful of points is an outcome; non-finite or mis-shaped points are a contract break."""
    model = ModelCloud.from_mesh(generate_log(1).scanned_mesh, 5000)
    res = register(model, np.random.default_rng(0).normal(size=(20, 3)))
    assert not res.quality_ok
    assert res.reason == "too_few_scene_points"
    with pytest.raises(PerceptionError):
        register(model, np.full((500, 3), np.nan))
    with pytest.raises(PerceptionError):
        register(model, np.zeros((500, 2)))


@pytest.mark.slow
def test_bench_registration_three_rendered_logs() -> None:
    """Three generated logs rendered by the simulated D435i register within 2° and 5 mm."""
    from bench.geo import bench_registration

    r = bench_registration(n_logs=3, seed=0)
    assert r["median_rot_err_deg"] < 2.0
    assert r["median_trans_err_m"] < 0.005
    assert r["n_wrong_flip_unflagged"] == 0
    for row in r["per_log"]:
        assert row["quality_ok"] or row["reason"]
