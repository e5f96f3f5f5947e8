"""Tests for perception.heap: what lies on what, the obstacles of one object, and the
tool-sized relief no mask explains, on depth frames made from a known height map."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from drivers.base import CameraIntrinsics, RGBDFrame
from perception.heap import HeapConfig, HeapView, TrayWalls, bed_out_of_view, top_first

H_M = 0.8  # camera height over the bed, looking straight down
K = CameraIntrinsics(200, 200, 500.0, 500.0, 100.0, 100.0)
PX_M = H_M / K.fx_px  # 1.6 mm a pixel at the bed


def T_base_cam() -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = H_M
    return T


def frame(height_m: NDArray[np.float64], noise_m: float = 0.0, seed: int = 0) -> RGBDFrame:
    rng = np.random.default_rng(seed)
    depth = (H_M - height_m + rng.normal(0.0, noise_m, height_m.shape)).astype(np.float32)
    return RGBDFrame(np.zeros((*height_m.shape, 3), np.uint8), depth, K, 0.0, 0)


def rect(v0: int, v1: int, u0: int, u1: int) -> NDArray[np.bool_]:
    m = np.zeros((200, 200), dtype=bool)
    m[v0:v1, u0:u1] = True
    return m


def crossing() -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """A flat bar (20 mm high) along u, a second (45 mm) lying across its middle."""
    low, high = rect(85, 115, 30, 170), rect(40, 160, 90, 110)
    h = np.zeros((200, 200))
    h[low] = 0.020
    h[high] = 0.045
    return h, low & ~high, high


def test_the_tool_lying_across_another_is_on_top() -> None:
    """The crossing's upper bar lies on the lower one; the lower one lies on nothing; top
    first puts the upper one first."""
    h, low, high = crossing()
    view = HeapView.of(frame(h, noise_m=0.002), T_base_cam(), [low, high])
    under = view.lies_on()
    assert under == (frozenset({1}), frozenset())
    assert top_first(under) == (1, 0)


def test_side_by_side_at_the_same_height_neither_lies_on_the_other() -> None:
    """Two bars touching side by side, equal height: no relation either way."""
    a, b = rect(60, 90, 30, 170), rect(90, 120, 30, 170)
    h = np.zeros((200, 200))
    h[a | b] = 0.02
    view = HeapView.of(frame(h, noise_m=0.002), T_base_cam(), [a, b])
    assert view.lies_on() == (frozenset(), frozenset())


def test_an_objects_obstacles_are_everything_else_with_its_owner() -> None:
    """The lower bar's obstacles are the upper bar's points (owner 1) and an unmasked
    stone's (owner -1), never its own, and the depth noise of the bare bed adds none."""
    h, low, high = crossing()
    stone = rect(20, 40, 20, 40)
    h[stone] = 0.03
    view = HeapView.of(frame(h, noise_m=0.003), T_base_cam(), [low, high])
    pts, ids = view.obstacles_for(0, np.array([0.0, 0.0, 0.0]))
    assert set(np.unique(ids)) == {-1, 1}
    # Owner 1's points stand at its height, the stone's at its own (a silhouette's fringe
    # aside); none at the bed.
    assert np.median(pts[ids == 1, 2]) == pytest.approx(0.045, abs=0.003)
    assert np.median(pts[ids == -1, 2]) == pytest.approx(0.03, abs=0.003)
    assert pts[:, 2].min() > 0.007
    # Thinned to a voxel each: far fewer points than pixels.
    assert 0 < len(pts) < int(high.sum() + stone.sum())
    assert not pts.flags.writeable


def test_tool_sized_relief_without_a_mask_is_reported_and_a_stone_is_not() -> None:
    """An unmasked bar 0.15 x 0.04 m is a region (its size and pixel box said); a 5 cm
    stone and a 10 mm twig are ballast; a masked object is never one."""
    h = np.zeros((200, 200))
    bar, stone, twig, masked = (rect(20, 45, 20, 120), rect(150, 180, 150, 180),
                                rect(60, 66, 140, 199), rect(120, 140, 20, 130))  # fmt: skip
    h[bar] = 0.03
    h[stone] = 0.04
    h[twig] = 0.01
    h[masked] = 0.02
    view = HeapView.of(frame(h, noise_m=0.002), T_base_cam(), [masked])
    regions = view.unrecognised_regions()
    assert len(regions) == 1
    r = regions[0]
    # 100 x 25 pixels, each 1.54 mm at the bar's top (0.77 m from the camera)
    assert r.length_m == pytest.approx(0.154, abs=0.005)
    assert r.width_m == pytest.approx(0.0385, abs=0.005)
    assert r.height_m == pytest.approx(0.03, abs=0.005)
    assert r.box_px[0] == pytest.approx(20, abs=2)
    assert r.box_px[2] == pytest.approx(120, abs=2)
    assert "0.15 x 0.04 m" in r.text()


@pytest.mark.parametrize(("height_m", "reported"), [(0.046, True), (0.014, False)])
def test_a_tool_on_its_edge_is_a_region_and_a_twig_of_its_width_is_not(
    height_m: float, reported: bool
) -> None:
    """A strip 0.14 m long and 10 mm across from above, narrower than a region's least
    width: standing 46 mm high it is a tool on its edge (B72 scene 25500: a pliers, and
    the run ended in ``Done`` with it on the bed), and is reported; 14 mm high it is a
    twig lying flat, and is not."""
    h = np.zeros((200, 200))
    strip = rect(60, 67, 40, 130)  # 7 x 90 pixels
    h[strip] = height_m
    regions = HeapView.of(frame(h, noise_m=0.002), T_base_cam(), []).unrecognised_regions()
    assert len(regions) == (1 if reported else 0)
    if reported:
        assert regions[0].width_m < HeapConfig().region_min_width_m
        assert regions[0].height_m == pytest.approx(height_m, abs=0.005)


def test_a_bare_noisy_bed_has_no_relief() -> None:
    """3 mm of depth noise on an empty bed leaves no relief, no region."""
    view = HeapView.of(frame(np.zeros((200, 200)), noise_m=0.003), T_base_cam(), [])
    assert int(view.relief.sum()) == 0
    assert view.unrecognised_regions() == ()


def test_a_mask_of_the_wrong_size_is_refused() -> None:
    """A mask not the frame's size is a ValueError naming both sizes."""
    with pytest.raises(ValueError, match=r"\(10, 10\)"):
        HeapView.of(frame(np.zeros((200, 200))), T_base_cam(), [np.zeros((10, 10), bool)],
                    HeapConfig())  # fmt: skip


# A tray whose walls, 40 mm high and 30 mm thick, fill the image's outer 12 pixels (their
# points lie 0.134 m or more off the middle: outside a bed of +-0.13 m).
TRAY = TrayWalls((-0.13, 0.13, -0.13, 0.13), 0.04, 0.03)


def tray(height_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """``height_m`` with ``TRAY``'s walls."""
    h = height_m.copy()
    h[:12, :] = h[-12:, :] = h[:, :12] = h[:, -12:] = 0.04
    return h


def test_the_trays_walls_are_obstacles_but_never_an_unrecognised_object() -> None:
    """Without the tray the walls are tool-sized relief no mask explains; with it they are
    not, though their points stay in the relief for the jaws to clear; a bar lying 12 mm
    from a wall is still reported, and so is one lying along a wall's top."""
    h = tray(np.zeros((200, 200)))
    assert HeapView.of(frame(h, noise_m=0.002), T_base_cam(), []).unrecognised_regions()
    cfg = HeapConfig(tray=TRAY)
    view = HeapView.of(frame(h, noise_m=0.002), T_base_cam(), [], cfg)
    assert view.unrecognised_regions() == ()
    walls = view.relief_points()
    assert len(walls) > 100
    assert np.all(np.max(np.abs(walls[:, :2]), axis=1) > 0.13)
    inside = h.copy()
    inside[40:65, 80:180] = 0.03  # x -0.03..0.123 m: its end 12 mm from the wall's face
    regions = HeapView.of(frame(inside, noise_m=0.002), T_base_cam(), [],
                          cfg).unrecognised_regions()  # fmt: skip
    assert len(regions) == 1
    assert regions[0].length_m == pytest.approx(0.14, abs=0.015)
    on_top = h.copy()
    on_top[40:140, 186:200] = 0.065  # a tool 25 mm thick lying along the wall's top
    regions = HeapView.of(frame(on_top, noise_m=0.002), T_base_cam(), [],
                          cfg).unrecognised_regions()  # fmt: skip
    assert len(regions) == 1
    assert regions[0].height_m == pytest.approx(0.065, abs=0.005)


def test_a_bed_out_of_view_is_named_by_the_edge_points_the_camera_cannot_see() -> None:
    """The camera sees +-0.16 m at the bed (+-0.152 m 40 mm over it): a bed of +-0.13 m with
    its walls is all in view; one running to x = 0.3 m is not, and the points named are
    those past the view's edge."""
    assert bed_out_of_view((-0.13, 0.13, -0.13, 0.13), 0.04, K, T_base_cam()) == ()
    unseen = bed_out_of_view((-0.13, 0.30, -0.13, 0.13), 0.04, K, T_base_cam())
    assert unseen
    assert min(x for x, _, _ in unseen) > 0.15
    # Its walls' tops out of view, the bed's floor under them in view: still named.
    tops = bed_out_of_view((-0.155, 0.155, -0.13, 0.13), 0.04, K, T_base_cam())
    assert tops
    assert {z for _, _, z in tops} == {0.04}


def test_a_region_the_last_look_reported_stays_one_a_little_shorter() -> None:
    """B99 35309: a screwdriver's handle read 0.12 m in one look and under 0.11 m in the
    next, and the run ended in ``Done`` with it on the bed. A bar 9 cm long is not a
    region on its own; it is where an earlier look reported one within 5 cm, and not
    where that was further; a 6 cm stone (under 0.7 x 0.11 m) never is."""
    h = np.zeros((200, 200))
    h[90:110, 70:130] = 0.03  # ~9 cm along u
    view = HeapView.of(frame(h, noise_m=0.002), T_base_cam(), [])
    assert view.unrecognised_regions() == ()
    (alone,) = HeapView.of(frame(np.where(rect(90, 110, 40, 160), 0.03, 0.0), noise_m=0.002),
                           T_base_cam(), []).unrecognised_regions()  # fmt: skip
    x, y, _ = alone.centre_base_m  # the same place, seen longer in an earlier look
    (kept,) = view.unrecognised_regions(seen_xy_m=[(x + 0.03, y)])
    assert kept.length_m == pytest.approx(0.09, abs=0.015)
    assert view.unrecognised_regions(seen_xy_m=[(x + 0.08, y)]) == ()
    stone = np.zeros((200, 200))
    stone[90:110, 80:120] = 0.03
    assert (
        HeapView.of(frame(stone, noise_m=0.002), T_base_cam(), []).unrecognised_regions(
            seen_xy_m=[(x, y)]
        )
        == ()
    )
