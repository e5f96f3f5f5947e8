"""``cellctl plan logs``: catalogue → MOEA/D grasps → job store, keyed by log_id."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_BUDGET

from cells.log_planner import load_log_plan
from controller.cli import main
from controller.config import load_config
from controller.jobs import JobStore
from controller.simwiring import sim_catalogue
from drivers.sim.logs import generate_log
from drivers.sim.scenes import default_config, generate_scene
from offline.plan_logs import plan_logs
from planning.log_grasp import LogGraspConfig, candidates_from_json, candidates_to_json
from planning.log_model import LogModel
from planning.moead import MOEADConfig

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def cell(tmp_path: Path) -> Path:
    """A copy of config/ whose log cell has a small MOEA/D budget."""
    shutil.copytree(REPO / "config", tmp_path / "config")
    path = tmp_path / "config" / "log_milling.toml"
    path.write_text(path.read_text() + SMALL_BUDGET)
    return path


def _plan(cell: Path, run: Path, *extra: str) -> int:
    return main(["plan", "logs", "--config", str(cell), "--run-dir", str(run), *extra])


def _last_json(capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    out = capsys.readouterr().out.strip().splitlines()
    parsed: dict[str, object] = json.loads(out[-1])
    return parsed


def _err_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    return err


def test_plans_two_scene_logs_that_round_trip(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The first two logs of the sim scene get ranked plans that read back identically."""
    run = tmp_path / "run"
    assert _plan(cell, run, "--logs", "2", "--json") == 0
    summary = _last_json(capsys)
    assert summary["planned"] == 2
    cfg = load_config(cell)
    scfg = replace(default_config("logs"), logs=(cfg.sim.n_objects, cfg.sim.n_objects))
    spec = generate_scene("logs", cfg.sim.scenario, cfg.sim.seed, scfg)
    expected = sorted(generate_log(o.seed).log_id for o in spec.objects[:2])
    with JobStore(run) as store:
        assert store.log_plans() == expected
        for log_id in expected:
            plan = store.log_plan(log_id)
            assert plan is not None
            model_json, cands_json = plan
            model = LogModel.from_json(model_json)
            cands = candidates_from_json(cands_json)
            assert model.log_id == log_id
            assert model.to_json() == model_json
            assert 1 <= len(cands) <= 5
            assert candidates_to_json(cands) == cands_json
            scores = [c.score for c in cands if c.feasible]
            assert scores == sorted(scores)
            assert len(model.design_joints) >= 1
            loaded = load_log_plan(store, log_id)
            assert loaded is not None
            assert loaded[0].to_json() == model_json
            assert candidates_to_json(loaded[1]) == cands_json
        assert load_log_plan(store, "log-unplanned") is None


def test_rerun_skips_and_all_replans(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without --all planned logs are left alone; with --all they are planned again."""
    run = tmp_path / "run"
    assert _plan(cell, run, "--logs", "2") == 0
    with JobStore(run) as store:
        ids = store.log_plans()
        first = {i: (store.log_plan(i), store.log_plan_created_ts(i)) for i in ids}
    capsys.readouterr()
    assert _plan(cell, run, "--logs", "2", "--json") == 0
    again = _last_json(capsys)
    assert (again["planned"], again["skipped"]) == (0, 2)
    with JobStore(run) as store:
        assert {i: (store.log_plan(i), store.log_plan_created_ts(i)) for i in ids} == first
    assert _plan(cell, run, "--logs", "2", "--all", "--json") == 0
    replanned = _last_json(capsys)
    assert (replanned["planned"], replanned["skipped"]) == (2, 0)
    with JobStore(run) as store:
        for i in ids:
            ts = store.log_plan_created_ts(i)
            assert ts is not None
            assert ts > (first[i][1] or 0.0)
            assert store.log_plan(i) == first[i][0]  # same seed, same plan


def test_seconds_per_log_are_printed(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each planned log prints its seconds and candidate count; the summary its mean."""
    assert _plan(cell, tmp_path / "run", "--logs", "1", "--no-progress") == 0
    out = capsys.readouterr().out
    assert " s " in out
    assert "candidates" in out
    assert "s per log" in out


def test_progress_bar_follows_each_log(cell: Path, tmp_path: Path) -> None:
    """The progress factory is opened per log with n_gen, fed every generation, closed."""
    cfg = load_config(cell)
    sources = sim_catalogue(cfg)[:2]
    seen: dict[str, list[int]] = {}
    closed: list[str] = []

    def factory(log_id: str, n_gen: int) -> tuple[Callable[[int, int], None], Callable[[], None]]:
        assert n_gen == 3
        seen[log_id] = []
        return (lambda g, n: seen[log_id].append(g)), (lambda: closed.append(log_id))

    small = LogGraspConfig(moead=MOEADConfig(n_partitions=2, n_gen=3, n_neighbors=5))
    with JobStore(tmp_path / "run") as store:
        rows = plan_logs(sources, store, small, progress=factory)
    assert [r.status for r in rows] == ["planned", "planned"]
    assert seen == {s.log_id: [1, 2, 3] for s in sources}
    assert closed == [s.log_id for s in sources]


def _scans(tmp_path: Path, seeds: tuple[int, ...]) -> Path:
    d = tmp_path / "scans"
    d.mkdir()
    design = {}
    for s in seeds:
        g = generate_log(s)
        g.scanned_mesh.export(d / f"scan-{s}.ply")
        design[f"scan-{s}"] = {
            "species": g.species.name,
            "joints": [j.to_dict() for j in g.design_joints],
        }
    (d / "design_joints.json").write_text(json.dumps(design))
    return d


def test_scans_dir_plans_each_mesh_by_its_name(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A real cell's scans (PLY meshes + design joints) are planned and keyed by file stem."""
    scans = _scans(tmp_path, (5, 6))
    run = tmp_path / "run"
    assert _plan(cell, run, "--scans-dir", str(scans), "--json") == 0
    assert _last_json(capsys)["planned"] == 2
    with JobStore(run) as store:
        assert store.log_plans() == ["scan-5", "scan-6"]
        plan = store.log_plan("scan-5")
    assert plan is not None
    model = LogModel.from_json(plan[0])
    g = generate_log(5)
    assert model.species == g.species
    assert model.design_joints == g.design_joints
    assert abs(model.length_m - g.length_m) < 0.05


def test_bad_scans_dirs_are_one_line(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A missing dir, a dir without meshes, a missing design file or entry: exit 2, one line."""
    run = tmp_path / "run"
    assert _plan(cell, run, "--scans-dir", str(tmp_path / "nope")) == 2
    assert "--scans-dir" in _err_line(capsys)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _plan(cell, run, "--scans-dir", str(empty)) == 2
    assert "one mesh per log" in _err_line(capsys)
    scans = _scans(tmp_path, (7,))
    design = scans / "design_joints.json"
    design.write_text(json.dumps({"other-log": {"species": "oak", "joints": []}}))
    assert _plan(cell, run, "--scans-dir", str(scans)) == 2
    assert "scan-7" in _err_line(capsys)
    design.write_text(json.dumps({"scan-7": {"species": "teak", "joints": []}}))
    assert _plan(cell, run, "--scans-dir", str(scans)) == 2
    assert "species" in _err_line(capsys)
    design.unlink()
    assert _plan(cell, run, "--scans-dir", str(scans)) == 2
    assert "design_joints.json" in _err_line(capsys)
    assert not (run / JobStore.FILE_NAME).exists()


def test_scan_in_millimetres_is_one_line(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A mesh exported in millimetres is refused with one line naming the file."""
    scans = _scans(tmp_path, (8,))
    g = generate_log(8)
    mm = g.scanned_mesh.copy()
    mm.apply_scale(1000.0)
    mm.export(scans / "scan-8.ply")
    assert _plan(cell, tmp_path / "run", "--scans-dir", str(scans)) == 2
    line = _err_line(capsys)
    assert "scan-8.ply" in line
    assert "mm" in line


def test_config_errors_are_one_line(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A tool-cell config or a too-small MOEA/D population exits 2 naming the key."""
    tools = cell.parent / "tool_sorting.toml"
    assert _plan(tools, tmp_path / "run") == 2
    assert "cell.kind" in _err_line(capsys)
    cell.write_text(cell.read_text().replace("n_partitions = 2", "n_partitions = 0"))
    assert _plan(cell, tmp_path / "run") == 2
    assert "planning.log_grasp.moead" in _err_line(capsys)
    cell.write_text(cell.read_text().replace("n_candidates = 5", "n_candidates = 5\nwieghts = [1]"))
    assert _plan(cell, tmp_path / "run") == 2
    assert "wieghts" in _err_line(capsys)


def test_job_store_log_plans_replace_and_persist(tmp_path: Path) -> None:
    """store_log_plan upserts by log_id; plans survive reopening; unknown ids are None."""
    with JobStore(tmp_path) as store:
        assert store.log_plans() == []
        assert store.log_plan("a") is None
        store.store_log_plan("b", '{"m": 1}', "[]")
        store.store_log_plan("a", '{"m": 2}', "[1]")
        store.store_log_plan("b", '{"m": 3}', "[2]")
    with JobStore(tmp_path) as store:
        assert store.log_plans() == ["a", "b"]
        assert store.log_plan("b") == ('{"m": 3}', "[2]")
        assert store.log_plan("a") == ('{"m": 2}', "[1]")
        assert store.counts()["pending"] == 0
        assert store.integrity_ok()


def test_catalogue_ids_match_the_scene_objects(cell: Path) -> None:
    """The sim catalogue is the scene's logs, one per object, in instance order."""
    cfg = load_config(cell)
    sources = sim_catalogue(cfg, seed=4)
    scfg = replace(default_config("logs"), logs=(cfg.sim.n_objects, cfg.sim.n_objects))
    spec = generate_scene("logs", cfg.sim.scenario, 4, scfg)
    assert [s.log_id for s in sources] == [generate_log(o.seed).log_id for o in spec.objects]
    model = sources[0].build_model()
    assert np.asarray(model.surface_points_m).shape[1] == 3
