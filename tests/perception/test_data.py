"""Tests of the YOLO-layout dataset: data files, label parsing, augmentation geometry."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from perception.augment import (
    AugmentConfig,
    Instances,
    fliplr,
    mosaic4,
    polygons_to_masks,
    random_affine,
)
from perception.data import (
    DatasetError,
    YoloDataset,
    collate,
    label_path_for,
    list_images,
    load_data_config,
    read_labels,
)
from perception.synth import draw_shapes_dataset

torch.set_num_threads(1)


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    "names_block",
    [
        "names: [drill, hammer, 'pliers']\n",
        "names:\n  - drill\n  - hammer\n  - pliers\n",
        'names:\n  0: drill   # comment\n  1: hammer\n  2: "pliers"\n',
    ],
)
def test_data_yaml_subset_forms(tmp_path: Path, names_block: str) -> None:
    """Inline lists, block lists and index mappings all give the same names."""
    src = _write(
        tmp_path / "ds" / "data.yaml",
        f"# CVAT export\npath: .\ntrain: images/train\nval: images/val\nnc: 3\n{names_block}",
    )
    cfg = load_data_config(src)
    assert cfg.names == ("drill", "hammer", "pliers")
    assert cfg.splits["train"] == ((tmp_path / "ds" / "images" / "train").resolve(),)
    assert "test" not in cfg.splits


ULTRALYTICS = """\
# Ultralytics YOLO, COCO8-style
path: {root}  # dataset root dir
train: images/train  # train images (relative to 'path')
val: images/val
test:  # test images (optional)

# Classes
names:
  0: drill
  1: hammer
  2: pliers

# Download script/URL (optional)
download: |
  from pathlib import Path
  dir = Path(yaml['path'])  # dataset root dir
  url = 'https://example.invalid/'
  for f in ['a.zip', 'b.zip']:
      print(url + f)
"""

CVAT = """\
names:
  0: drill
  1: hammer
  2: pliers
path: .
train: train.txt
val: [images/val, images/val2]
test: images/test
"""


def _images(root: Path, split: str, n: int) -> list[Path]:
    out = []
    for i in range(n):
        img = root / "images" / split / f"{split}_{i}.png"
        img.parent.mkdir(parents=True, exist_ok=True)
        img.write_bytes(b"")
        out.append(img)
    return out


def test_ultralytics_export_absolute_path_mapping_names_and_download_block(
    tmp_path: Path,
) -> None:
    """An Ultralytics data.yaml (absolute ``path``, ``{0: drill}`` names, an empty ``test``,
    a ``download: |`` script block) loads, the block ignored."""
    root = tmp_path / "datasets" / "tools8"
    _images(root, "train", 2)
    _images(root, "val", 1)
    src = _write(tmp_path / "cfg" / "tools8.yaml", ULTRALYTICS.format(root=root))
    cfg = load_data_config(src)
    assert cfg.names == ("drill", "hammer", "pliers")
    assert cfg.root == root.resolve()
    assert "test" not in cfg.splits
    assert len(list_images(cfg.splits["train"])) == 2


def test_cvat_export_txt_list_split_list_and_relative_path(tmp_path: Path) -> None:
    """A CVAT Ultralytics export (``path: .``, a train.txt of image paths, a val given as a
    list of folders) resolves every split against the file's folder."""
    root = tmp_path / "export"
    train = _images(root, "train", 3)
    _images(root, "val", 1)
    _images(root, "val2", 2)
    _images(root, "test", 1)
    _write(root / "train.txt", "".join(f"images/train/{p.name}\n" for p in train))
    cfg = load_data_config(_write(root / "data.yaml", CVAT))
    assert cfg.splits["train"] == ((root / "train.txt").resolve(),)
    assert [p.name for p in list_images(cfg.splits["train"])] == [p.name for p in train]
    assert len(list_images(cfg.splits["val"])) == 3
    assert len(list_images(cfg.splits["test"])) == 1


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("train: t\nval: v\nnames: [a, b\n", r"bad\.yaml:\d+: invalid YAML"),
        ("- just\n- a list\n", "expected a mapping"),
        ("train: t\nval: v\nnames:\n  0: a\n  2: c\n", "0..n-1"),
        ("train: t\nval: v\nnc: many\nnames: [a]\n", "nc must be a whole number"),
        ("train: [t, 3]\nval: v\nnames: [a]\n", "entries must be paths"),
        ("", "empty data file"),
    ],
)
def test_malformed_data_yaml_is_a_dataset_error(tmp_path: Path, text: str, match: str) -> None:
    """Broken YAML, a non-mapping, gapped names, a bad nc or a non-path split each raise
    DatasetError naming the file (and the line where YAML knows it)."""
    with pytest.raises(DatasetError, match=match):
        load_data_config(_write(tmp_path / "bad.yaml", text))


def test_data_json_and_folder_lookup(tmp_path: Path) -> None:
    """A folder holding data.json is accepted; relative splits resolve against it."""
    _write(
        tmp_path / "data.json",
        json.dumps({"train": "images/train", "val": "images/val", "names": ["log"]}),
    )
    cfg = load_data_config(tmp_path)
    assert cfg.names == ("log",)
    assert cfg.splits["val"] == (tmp_path.resolve() / "images" / "val",)


def test_data_yaml_errors_name_the_file(tmp_path: Path) -> None:
    """nc disagreeing with names, or a missing val split, raises DatasetError with the path."""
    bad = _write(tmp_path / "a.yaml", "train: t\nval: v\nnc: 2\nnames: [x]\n")
    with pytest.raises(DatasetError, match=r"a\.yaml"):
        load_data_config(bad)
    no_val = _write(tmp_path / "b.yaml", "train: t\nnames: [x]\n")
    with pytest.raises(DatasetError, match="'train' and 'val'"):
        load_data_config(no_val)


def test_label_path_mirrors_images_folder() -> None:
    """images/<split>/x.jpg maps to labels/<split>/x.txt."""
    assert label_path_for(Path("/d/images/train/a.b.jpg")) == Path("/d/labels/train/a.b.txt")


def test_read_labels_boxes_polygons_and_missing(tmp_path: Path) -> None:
    """Box and polygon lines parse to normalised boxes; a missing file means no objects."""
    p = _write(tmp_path / "l.txt", "0 0.5 0.5 0.2 0.4\n\n1 0.1 0.1 0.3 0.1 0.3 0.5\n")
    lab = read_labels(p, 2)
    assert lab.cls.tolist() == [0, 1]
    np.testing.assert_allclose(lab.boxes_cxcywh[0], [0.5, 0.5, 0.2, 0.4], atol=1e-6)
    np.testing.assert_allclose(lab.boxes_cxcywh[1], [0.2, 0.3, 0.2, 0.4], atol=1e-6)
    assert lab.polygons[1].shape == (3, 2)
    assert len(read_labels(tmp_path / "none.txt", 2).cls) == 0


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("0 0.5 0.5 0.2", "fields"),
        ("3 0.5 0.5 0.2 0.2", "class 3 outside"),
        ("0 0.5 abc 0.2 0.2", "not numbers"),
        ("0 0.5 0.5 1.7 0.2", "normalised"),
        ("0 0.5 0.5 0.0 0.2", "> 0"),
    ],
)
def test_malformed_label_lines_name_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    """A bad line raises DatasetError naming the file, the 1-based line and the problem."""
    p = _write(tmp_path / "bad.txt", f"0 0.5 0.5 0.1 0.1\n{line}\n")
    with pytest.raises(DatasetError, match=message) as info:
        read_labels(p, 3)
    assert info.value.line == 2
    assert str(info.value).startswith(f"{p}:2:")


def test_dataset_samples_and_collate(tmp_path: Path) -> None:
    """Samples are RGB CHW uint8 squares with normalised targets; collate indexes images."""
    cfg = load_data_config(draw_shapes_dataset(tmp_path / "d", 12, seed=2, imgsz_hw=(96, 128)))
    imgs = list_images(cfg.splits["train"])
    (label_path_for(imgs[0])).unlink()  # an image without a label file is an empty image
    ds = YoloDataset(imgs, 3, 64, augment=True, segment=False, seed=1)
    samples = [ds[i] for i in range(3)]
    for s in samples:
        assert s.image.shape == (3, 64, 64)
        assert s.image.dtype == torch.uint8
        t = s.targets
        assert bool(((t[:, 2:] >= 0) & (t[:, 2:] <= 1)).all())
    batch = collate(samples)
    assert batch.images.shape == (3, 3, 64, 64)
    assert set(batch.targets[:, 0].long().tolist()) <= {0, 1, 2}
    assert torch.equal(ds[1].image, ds[1].image)  # reproducible from (seed, epoch, index)


def test_letterboxed_val_sample_keeps_label_geometry(tmp_path: Path) -> None:
    """Without augmentation a 96x128 image letterboxes to 64x64 and boxes follow the gain."""
    root = tmp_path / "d"
    img = np.zeros((96, 128, 3), np.uint8)
    import cv2

    (root / "images" / "val").mkdir(parents=True)
    cv2.imwrite(str(root / "images" / "val" / "a.png"), img)
    _write(root / "labels" / "val" / "a.txt", "0 0.5 0.5 0.25 0.5\n")
    ds = YoloDataset([root / "images" / "val" / "a.png"], 1, 64, augment=False, segment=False)
    t = ds[0].targets[0]
    # gain 0.5: the box is 16x24 px, centred; the image is 64x48 with 8 px pad top and bottom.
    np.testing.assert_allclose(t[2:].numpy(), [0.5, 0.5, 16 / 64, 24 / 64], atol=1e-6)


def test_fliplr_and_mosaic_geometry() -> None:
    """Flip mirrors boxes; Mosaic keeps all boxes on its 2s canvas."""
    img = np.zeros((10, 20, 3), np.uint8)
    inst = Instances(
        np.array([0]),
        np.array([[2.0, 1, 6, 5]], np.float32),
        [np.array([[2.0, 1], [6, 1], [6, 5]], np.float32)],
    )
    _, flipped = fliplr(img, inst)
    np.testing.assert_allclose(flipped.boxes[0], [14, 1, 18, 5])
    assert flipped.segments is not None
    np.testing.assert_allclose(flipped.segments[0][:, 0], [18, 14, 14])
    rng = np.random.default_rng(0)
    imgs = [np.full((32, 32, 3), i * 50, np.uint8) for i in range(4)]
    labs = [
        Instances(np.array([i]), np.array([[4.0, 4, 20, 20]], np.float32), None) for i in range(4)
    ]
    canvas, merged = mosaic4(imgs, labs, 32, rng, segment=False)
    assert canvas.shape == (64, 64, 3)
    assert len(merged) == 4
    assert bool((merged.boxes >= 0).all())
    assert bool((merged.boxes <= 64).all())


def test_random_affine_moves_boxes_with_pixels() -> None:
    """After a random affine, a white square's box still covers the white pixels."""
    img = np.zeros((64, 64, 3), np.uint8)
    img[20:40, 10:30] = 255
    inst = Instances(np.array([0]), np.array([[10.0, 20, 30, 40]], np.float32), None)
    cfg = AugmentConfig(degrees=0.0, translate=0.1, scale=0.3)
    out, moved = random_affine(img, inst, cfg, np.random.default_rng(5), (64, 64))
    ys, xs = np.nonzero(out[:, :, 0] > 127)
    x1, y1, x2, y2 = moved.boxes[0]
    assert abs(xs.min() - x1) <= 1.5
    assert abs(ys.min() - y1) <= 1.5
    assert abs(xs.max() + 1 - x2) <= 1.5
    assert abs(ys.max() + 1 - y2) <= 1.5


def test_polygons_rasterise_at_quarter_size() -> None:
    """A 40x40 px square polygon becomes a 10x10 patch of a 1/4-size mask."""
    sq = np.array([[0, 0], [40, 0], [40, 40], [0, 40]], np.float32)
    m = polygons_to_masks([sq], (64, 64))
    assert m.shape == (1, 16, 16)
    assert 90 <= int(m.sum()) <= 121
