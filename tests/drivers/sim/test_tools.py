"""Tests for the seeded tool families of drivers.sim.tools."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim.tools import (
    CLASS_IDS,
    CLASS_NAMES,
    GRASP_WIDTH_MAX_M,
    GRASP_WIDTH_MIN_M,
    TABLE17_FRICTION,
    TABLE17_MASS_KG,
    generate_tool,
)


@pytest.mark.parametrize("class_name", CLASS_NAMES)
def test_every_class_generates_within_the_gripper_range(class_name: str) -> None:
    """Every class, over many seeds, has a grasp width inside the gripper's 10–120 mm."""
    widths = [generate_tool(class_name, s).grasp_width_m for s in range(25)]
    assert min(widths) >= GRASP_WIDTH_MIN_M
    assert max(widths) <= GRASP_WIDTH_MAX_M
    assert max(widths) - min(widths) > 1e-3  # the family varies


def test_class_ids_are_fixed() -> None:
    """Class ids are drill 0, hammer 1, pliers 2, screwdriver 3, wrench 4."""
    assert CLASS_IDS == {"drill": 0, "hammer": 1, "pliers": 2, "screwdriver": 3, "wrench": 4}
    for name, cid in CLASS_IDS.items():
        assert generate_tool(name, 3).class_id == cid


@pytest.mark.parametrize("class_name", CLASS_NAMES)
def test_mass_and_friction_follow_table_17(class_name: str) -> None:
    """Mass and pad-tool μ are those of paper 001 Table 17."""
    t = generate_tool(class_name, 11)
    assert t.mass_kg == pytest.approx(TABLE17_MASS_KG[class_name])
    assert t.friction == pytest.approx(TABLE17_FRICTION[class_name])
    assert TABLE17_MASS_KG == {"drill": 1.80, "hammer": 1.25, "pliers": 0.62,
                               "screwdriver": 0.35, "wrench": 0.50}  # fmt: skip


@pytest.mark.parametrize("class_name", CLASS_NAMES)
def test_same_seed_same_tool_other_seed_other_tool(class_name: str) -> None:
    """A (class, seed) pair always gives the same mesh; another seed changes the shape."""
    a, b, c = (
        generate_tool(class_name, 5),
        generate_tool(class_name, 5),
        generate_tool(class_name, 6),
    )
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert a.colour_rgb == b.colour_rgb
    assert not np.allclose(a.mesh.extents, c.mesh.extents)


@pytest.mark.parametrize("class_name", CLASS_NAMES)
def test_tool_rests_on_its_frame_plane_and_com_is_inside(class_name: str) -> None:
    """The tool's lowest point is at z = 0, its footprint centred, its COM inside its bounds."""
    t = generate_tool(class_name, 2)
    lo, hi = t.mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-9)
    assert (lo[0] + hi[0]) / 2 == pytest.approx(0.0, abs=1e-9)
    assert (lo[1] + hi[1]) / 2 == pytest.approx(0.0, abs=1e-9)
    assert np.all(t.com_m >= lo)
    assert np.all(t.com_m <= hi)
    assert np.all(t.grasp_point_m >= lo - 1e-9)
    assert np.all(t.grasp_point_m <= hi + 1e-9)
    assert not t.com_m.flags.writeable


def test_hammer_centre_of_mass_lies_near_the_head() -> None:
    """The steel head at +x pulls the hammer's COM well past the middle toward it."""
    for seed in range(10):
        t = generate_tool("hammer", seed)
        lo, hi = t.mesh.bounds
        length = hi[0] - lo[0]
        assert t.com_m[0] > lo[0] + 0.7 * length


def test_wrench_is_shiny_and_drill_is_not() -> None:
    """All-steel wrenches are fully specular; plastic drills hardly at all."""
    assert generate_tool("wrench", 1).specular == pytest.approx(1.0)
    assert generate_tool("drill", 1).specular < 0.1


def test_unknown_class_raises() -> None:
    """An unknown class name is a ValueError naming the known ones."""
    with pytest.raises(ValueError, match="drill"):
        generate_tool("chisel", 0)
