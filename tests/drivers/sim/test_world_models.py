"""The world's contact models: holding (paper 001 Table 17), cutting force, clamp deflection."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from drivers.sim.physics_plants import (
    CutInput,
    clamp_deflection_m,
    cutting_force_n,
    hold_capacity_n,
    hold_required_n,
)
from drivers.sim.world import _reduced_hull

# Paper 001 Table 17: mass, F_n, μ, F_available, F_required at a_max = 1 m/s².
TABLE_17 = [
    ("drill", 1.80, 15.47, 0.46, 28.46, 19.46),
    ("hammer", 1.25, 13.62, 0.50, 27.24, 13.51),
    ("pliers", 0.62, 10.35, 0.48, 19.87, 6.70),
    ("screwdriver", 0.35, 8.05, 0.47, 15.13, 3.78),
    ("wrench", 0.50, 9.22, 0.44, 16.23, 5.41),
]


@pytest.mark.parametrize(("name", "m", "fn", "mu", "avail", "req"), TABLE_17)
def test_hold_model_reproduces_table_17(
    name: str, m: float, fn: float, mu: float, avail: float, req: float
) -> None:
    """Four pads at F_n give 4 μ F_n and the need is m (g + 1 m/s²), as in Table 17."""
    assert hold_capacity_n(mu, [fn] * 4) == pytest.approx(avail, abs=0.02)
    assert hold_required_n(m, 1.0) == pytest.approx(req, abs=0.02)


def test_cutting_force_follows_kienzle() -> None:
    """Feed per tooth h = v_f / (n z); F = k_c1.1 b h^(1 - m_c); unknown species refused."""
    cut = CutInput((0, 0, 0), (0, 0, -1), feed_m_s=0.45 / 60, depth_m=0.03, log_diameter_m=0.1)
    h_mm = 0.45 / 60 / (18000 / 60 * 2) * 1e3
    assert cutting_force_n(cut) == pytest.approx(22.0 * 30.0 * h_mm**0.65)
    deeper = CutInput((0, 0, 0), (0, 0, -1), 0.45 / 60, 0.05, 0.1)
    assert cutting_force_n(deeper) == pytest.approx(cutting_force_n(cut) * 5 / 3)
    with pytest.raises(ValueError, match="unknown species"):
        cutting_force_n(CutInput((0, 0, 0), (0, 0, -1), 0.0075, 0.03, 0.1, species="oak"))


def test_clamp_deflection_inside_and_overhang() -> None:
    """Stiff beam: springs alone give F/k at a jaw and more beyond it; bending adds sag."""
    k, e, d = 2.0e5, 10.0e9, 0.1
    at_jaw = clamp_deflection_m(100.0, 0.4, -0.4, 0.4, k, e, d)
    assert at_jaw == pytest.approx(100.0 / k)
    mid = clamp_deflection_m(100.0, 0.0, -0.4, 0.4, k, e, d)
    ei = e * math.pi * d**4 / 64
    assert mid == pytest.approx(100.0 / k / 2 + 100.0 * 0.8**3 / (48 * ei))
    over = clamp_deflection_m(100.0, 0.7, -0.4, 0.4, k, e, d)
    assert over > 2 * at_jaw
    assert clamp_deflection_m(100.0, -0.7, -0.4, 0.4, k, e, d) == pytest.approx(over)
    short = clamp_deflection_m(100.0, 0.7, -0.1, 0.1, k, e, d)
    assert short > 3 * over


def test_reduced_hull_is_small_and_close() -> None:
    """A 1000-vertex hull is cut to 64 vertices and keeps its extent within 2 mm."""
    mesh = trimesh.creation.cylinder(radius=0.05, height=0.2, sections=500)
    reduced = _reduced_hull(mesh, 64)
    assert len(reduced.vertices) <= 64
    np.testing.assert_allclose(reduced.bounds, mesh.bounds, atol=2e-3)
    assert reduced.volume > 0.95 * mesh.volume
    small = trimesh.creation.box((0.1, 0.1, 0.1))
    assert len(_reduced_hull(small, 64).vertices) == 8
