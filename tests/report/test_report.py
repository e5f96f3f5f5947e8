"""``cellctl report`` renders any run directory into valid PNGs, an HTML page and numbers."""

from __future__ import annotations

import hashlib
import json
import shutil
import sqlite3
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cellharness import CellRun, run_fake_cell
from conftest import CELLCTL, ENV, REPO
from PIL import Image

from controller.jobs import JobStore
from controller.machine import CellMachine
from controller.wiring import Wiring


class _Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.srcs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "img":
            self.srcs.extend(v for k, v in attrs if k == "src" and v)


def _report(
    run_dir: Path, *extra: str, weights: Path | None = None
) -> subprocess.CompletedProcess[str]:
    w = weights or run_dir / "no-weights"
    return subprocess.run(
        [CELLCTL, "report", str(run_dir), "--weights-dir", str(w), *extra],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        env=ENV,
        check=False,
    )


def _images(index: Path) -> list[Path]:
    """Every image the page references, each asserted to be a non-trivial PNG."""
    parser = _Images()
    parser.feed(index.read_text(encoding="utf-8"))
    paths = [index.parent / s for s in parser.srcs]
    for p in paths:
        with Image.open(p) as im:
            assert im.format == "PNG", p
            assert im.width >= 300, (p, im.size)
            assert im.height >= 200, (p, im.size)
            px = np.asarray(im.convert("RGB"), dtype=np.float64)
        assert px.std() > 5.0, f"{p} is (nearly) one colour"
        assert len(np.unique(px.reshape(-1, 3), axis=0)) > 20, p
    return paths


def _inject(machine: CellMachine, wiring: Wiring) -> None:
    assert wiring.injector is not None
    wiring.injector.inject("slip")
    wiring.injector.inject("perception_miss")
    wiring.injector.inject("move:picker:approach")


@pytest.fixture(scope="module")
def tools_run(tmp_path_factory: pytest.TempPathFactory) -> CellRun:
    """A fake tools cell run with a slip, a perception miss and a drive fault."""
    d = tmp_path_factory.mktemp("tools_run")
    return run_fake_cell(setup=_inject, n_objects=4, keep_dir=d)


@pytest.fixture(scope="module")
def tools_report(tools_run: CellRun) -> Path:
    """The report of ``tools_run``, rendered once by the CLI."""
    before = hashlib.sha256((tools_run.run_dir / "jobs.sqlite").read_bytes()).hexdigest()
    res = _report(tools_run.run_dir)
    assert res.returncode == 0, res.stderr
    after = hashlib.sha256((tools_run.run_dir / "jobs.sqlite").read_bytes()).hexdigest()
    assert before == after, "the report modified the job store"
    return tools_run.run_dir / "report"


def test_every_referenced_image_is_a_valid_png(tools_report: Path) -> None:
    """The page references the success, TCT, failure, state and timeline plots, all valid."""
    names = {p.name for p in _images(tools_report / "index.html")}
    assert {
        "success.png",
        "task_completion_time.png",
        "failures.png",
        "state_diagram.png",
        "timeline.png",
    } <= names


def test_summary_matches_the_job_store(tools_run: CellRun, tools_report: Path) -> None:
    """summary.json counts, per class counts, attempts and visits equal the run's own."""
    s = json.loads((tools_report / "summary.json").read_text())
    with JobStore(tools_run.run_dir) as store:
        counts = store.counts()
        jobs = store.all()
    for status, n in counts.items():
        assert s["jobs"][status] == n
    assert s["jobs"]["jobs"] == len(jobs)
    assert s["jobs"]["attempts"] == sum(j.attempts for j in jobs)
    for j in jobs:
        assert s["jobs"]["per_class"][j.label]["done"] == (j.status == "done")
    assert s["jobs"]["success_per_attempt"] == pytest.approx(
        counts["done"] / sum(j.attempts for j in jobs)
    )
    assert s["tct_s"]["overall"]["n"] == sum(j.cycle_time_s is not None for j in jobs)
    assert s["visits"] == tools_run.summary.visits
    assert s["cell"] == "tools"


def test_failure_breakdown_counts_injected_faults(tools_run: CellRun, tools_report: Path) -> None:
    """Injected slip/perception miss/drive fault land in paper 001's modes; recoveries follow."""
    s = json.loads((tools_report / "summary.json").read_text())
    seen = tools_run.machine.faults_seen
    modes = s["faults"]["by_paper_mode"]
    assert modes["dynamic slippage"] == seen["slip"] >= 1
    assert modes["perception interference"] == seen["perception_miss"] >= 1
    assert modes["other"] == seen["driver_fault"] >= 1
    assert s["faults"]["total"] == sum(seen.values())
    assert s["recoveries"]["total"] == sum(seen.values())
    assert s["recoveries"]["by_action"]["retry_perceive"] >= 2


def test_missing_run_dir_is_one_line_exit_2(tmp_path: Path) -> None:
    """A run directory that does not exist: exit 2, one line naming it, no traceback."""
    res = _report(tmp_path / "nope")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1
    assert str(tmp_path / "nope") in lines[0]
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("case", ["empty", "not_a_store", "no_jobs_table"])
def test_unusable_run_dirs_are_one_line(tmp_path: Path, case: str) -> None:
    """Nothing to report, a garbage job store, a database without jobs: one line, exit 2."""
    if case == "not_a_store":
        (tmp_path / "jobs.sqlite").write_bytes(b"this is not sqlite" * 100)
    elif case == "no_jobs_table":
        conn = sqlite3.connect(tmp_path / "jobs.sqlite")
        conn.execute("CREATE TABLE other (x INTEGER)")
        conn.commit()
        conn.close()
    res = _report(tmp_path)
    assert res.returncode == 2, res.stdout
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr
    assert str(tmp_path) in res.stderr


def test_crashed_run_with_bad_lines_scenarios_and_bench(tools_run: CellRun, tmp_path: Path) -> None:
    """A crashed run (open job, torn log line), scenarios, bench and PR files still render."""
    run = tmp_path / "run"
    shutil.copytree(tools_run.run_dir, run, ignore=shutil.ignore_patterns("report", "*.sock"))
    conn = sqlite3.connect(run / "jobs.sqlite")
    conn.execute(
        "UPDATE jobs SET status='active', finished_ts=NULL WHERE id=(SELECT MAX(id) FROM jobs)"
    )
    conn.execute("""UPDATE jobs SET hint_json=json_set(hint_json, '$.scenario',
                    CASE WHEN id % 2 THEN 'A' ELSE 'B' END)""")
    conn.commit()
    conn.close()
    with (run / "logs" / "cellctl.jsonl").open("a") as fh:
        fh.write('not json at all\n[1, 2]\n{"event": "state_entered", "ts": "2026-12-')
    (run / "bench").mkdir()
    (run / "bench" / "localize.json").write_text(
        json.dumps(
            {
                "bed_mean_euclidean_err_m": 0.0031,
                "mean_euclidean_err_m": 0.0012,
                "nested": {"fps": 87.5},
                "rows": [1, 2],
            }
        )
    )
    (run / "bench" / "broken.json").write_text("{")
    weights = tmp_path / "weights"
    weights.mkdir()
    shutil.copyfile(tools_run.run_dir / "report" / "success.png", weights / "ra-yolo_PR_curve.png")
    (weights / "eval_test.json").write_text(
        json.dumps(
            {
                "box": {
                    "overall": {
                        "precision": 0.9,
                        "recall": 0.8,
                        "f1": 0.85,
                        "map50": 0.91,
                        "map50_95": 0.6,
                    },
                    "per_class": [{"class": "hammer"}],
                },
                "flip_tta": True,
            }
        )
    )
    res = _report(run, "--out", str(tmp_path / "out"), weights=weights)
    assert res.returncode == 0, res.stderr
    out = tmp_path / "out"
    names = {p.name for p in _images(out / "index.html")}
    assert "perception_ra-yolo_PR_curve.png" in names
    s = json.loads((out / "summary.json").read_text())
    assert s["jobs"]["active"] == 1
    assert s["sources"]["unparsed_log_lines"] >= 2
    assert set(s["jobs"]["per_scenario"]) == {"A", "B"}
    assert set(s["tct_s"]["per_scenario"]) <= {"A", "B"}
    assert s["measured"]["tools_localisation_err_m"] == pytest.approx(0.0012)
    assert s["measured"]["tools_fps"] == pytest.approx(87.5)
    assert s["measured"]["tools_map50"] == pytest.approx(0.91)
    # The row's command names the file and the flag the model was evaluated with.
    assert "--flip-tta` (eval_test.json)" in s["commands"]["tools_map50"]
    from report.analysis import readme_results_table

    assert "--flip-tta" in readme_results_table(s)
    assert any("broken.json" in n for n in s["notes"])
    page = (out / "index.html").read_text()
    assert "mean_euclidean_err_m" in page
    assert "1.20 mm" in page


def _candidates(n: int, seed: int) -> list[dict[str, Any]]:
    """Candidate dicts in ``planning.log_grasp.LogGraspCandidate.to_dict`` form."""
    from planning.log_grasp import LogGraspCandidate

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        F = rng.uniform(0.1, 2.0, 6)
        c = LogGraspCandidate(
            d_m=float(rng.uniform(0, 1)),
            L_m=float(rng.uniform(0.2, 1.0)),
            theta_rad=float(rng.uniform(-np.pi, np.pi)),
            objectives=F,
            feasible=bool(rng.random() > 0.25),
            score=float(F.sum()),
            T_log_grasp=np.eye(4),
        )
        out.append(c.to_dict())
    return sorted(out, key=lambda c: c["score"])


def test_logs_run_has_pareto_and_log_numbers(tmp_path: Path) -> None:
    """A logs run with stored candidates draws the Pareto plot and reports grasp/prep numbers."""
    run = run_fake_cell(cell="logs", n_objects=2, keep_dir=tmp_path)
    with JobStore(run.run_dir) as store:
        for j in store.all():
            store.store_candidates(j.id, _candidates(40, j.id))
    res = _report(run.run_dir)
    assert res.returncode == 0, res.stderr
    rep = run.run_dir / "report"
    assert "grasp_pareto.png" in {p.name for p in _images(rep / "index.html")}
    s = json.loads((rep / "summary.json").read_text())
    assert s["cell"] == "logs"
    assert s["grasp"]["stable_rate"] == 1.0  # no faults: every grasp lifted
    assert s["grasp"]["task_relevant_rate"] == 1.0  # the fake mills within 0.1 mm
    assert len(s["preparation_s"]["per_job"]) == 2
    assert s["measured"]["logs_joint_fit_m"] == pytest.approx(0.1e-3)


def test_readme_table_shape(tools_report: Path) -> None:
    """One header, one rule and a row per metric, four cells each, '–' where no data."""
    from report.analysis import readme_results_table

    s = json.loads((tools_report / "summary.json").read_text())
    table = readme_results_table(s)
    lines = table.strip().splitlines()
    assert lines[0] == "| metric | paper | measured | command |"
    assert lines[1] == "| --- | --- | --- | --- |"
    rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]
    assert len(rows) == 17
    assert all(len(r) == 4 for r in rows)
    by = {r[0]: r for r in rows}
    overall = by["tools: grasp success, overall, per attempt"]
    assert overall[1] == "91.8 %"
    assert overall[2] == f"{100 * s['jobs']['success_per_attempt']:.1f} %"
    assert by["logs: stable grasp rate (held through milling, no slip or drift)"][2] == "–"
    assert by["tools: mAP@0.5"][2] == "–"
    merged = readme_results_table([s, {"measured": {"logs_stable_grasp": 0.5}}])
    assert (
        "| logs: stable grasp rate (held through milling, no slip or drift) | 71 % | 50.0 % |"
        in merged
    )


def test_rotated_logs_in_another_folder(tools_run: CellRun, tmp_path: Path) -> None:
    """Logs split over ``cellctl.jsonl.1`` and ``cellctl.jsonl`` in ``--log-dir`` read in order."""
    run = tmp_path / "run"
    run.mkdir()
    shutil.copyfile(tools_run.run_dir / "jobs.sqlite", run / "jobs.sqlite")
    lines = (tools_run.run_dir / "logs" / "cellctl.jsonl").read_text().splitlines(keepends=True)
    logs = tmp_path / "elsewhere"
    logs.mkdir()
    half = len(lines) // 2
    (logs / "cellctl.jsonl.1").write_text("".join(lines[:half]))
    (logs / "cellctl.jsonl").write_text("".join(lines[half:]))
    res = _report(run, "--log-dir", str(logs), "--readme")
    assert res.returncode == 0, res.stderr
    assert "| tools: grasp success, overall, per attempt | 91.8 % |" in res.stdout
    s = json.loads((run / "report" / "summary.json").read_text())
    assert s["visits"] == tools_run.summary.visits
    assert len(s["sources"]["log_files"]) == 2
    _images(run / "report" / "index.html")


def test_odd_values_become_notes_not_tracebacks(tmp_path: Path) -> None:
    """Wrongly typed log fields and unplottable candidates: the report renders with a note."""
    from report.analysis import ReportConfig
    from report.build import build_report

    with JobStore(tmp_path) as store:
        job = store.add("logs", "log000", hint={"scenario": 3})
        store.activate(job.id)
        store.store_candidates(job.id, [{"objectives": ["x", 1], "feasible": True}])
    (tmp_path / "logs").mkdir()
    recs = [
        {"event": "state_entered", "state": 7, "job": "1", "ts": "2026-12-12T10:00:00Z"},
        {"event": "fault_raised", "cause": None, "ts": "yesterday"},
        {"event": "job_done", "job_id": 1, "milling_error_mm": {"J0": "big"}, "ts": 5},
        {"event": "recovery_diagnosed", "action": ["x"], "ts": "2026-12-12T10:00:01Z"},
    ]
    (tmp_path / "logs" / "cellctl.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    index = build_report(tmp_path, config=ReportConfig(weights_dir=tmp_path / "none"))
    s = json.loads((index.parent / "summary.json").read_text())
    assert s["jobs"]["active"] == 1
    assert s["faults"]["by_cause"] == {"unknown": 1}
    assert any("pareto" in n for n in s["notes"])
    _images(index)


def test_run_level_scenario_splits_the_completion_times(tools_run: CellRun, tmp_path: Path) -> None:
    """A ``scenario`` on ``run_started`` applies to the run's jobs: TCT and success for A."""
    from report.analysis import ReportConfig
    from report.build import build_report

    shutil.copytree(tools_run.run_dir, tmp_path / "run", ignore=shutil.ignore_patterns("report"))
    log = tmp_path / "run" / "logs" / "cellctl.jsonl"
    recs = [json.loads(x) for x in log.read_text().splitlines()]
    for r in recs:
        if r["event"] == "run_started":
            r["scenario"] = "A"
    log.write_text("".join(json.dumps(r) + "\n" for r in recs))
    index = build_report(tmp_path / "run", config=ReportConfig(weights_dir=tmp_path))
    s = json.loads((index.parent / "summary.json").read_text())
    assert s["tct_s"]["per_scenario"]["A"]["n"] == s["tct_s"]["overall"]["n"]
    assert s["measured"]["tools_success_A"] == s["measured"]["tools_success_overall"]
    assert s["measured"]["tools_tct_B_s"] is None


def test_bench_results_fill_the_table_with_their_own_commands(tmp_path: Path) -> None:
    """`bench cell` results give the success, TCT and log rows, each with the command
    that produced it; overall success weighs the scenarios by their trials, and two
    benches of one scenario are pooled into its row; the README block between the
    markers is replaced and nothing else."""
    from controller.commands_report import BEGIN, END, replace_results_block
    from report.analysis import bench_measured, readme_results_table

    a = {
        "cell": "tools",
        "scenario": "A",
        "trials": 200,
        "success_rate": 0.56,
        "tct_s": [20.0, 24.0],
        "tct_paper_s": [4.0, 6.0],
        "command": "cellctl bench cell --cell tools --scenario A",
    }
    b = {
        "cell": "tools",
        "scenario": "B",
        "trials": 50,
        "success_rate": 0.2,
        "tct_s": [30.0],
        "command": "cellctl bench cell --cell tools --scenario B",
    }
    logs = {
        "cell": "logs", "logs": 18, "stable_grasp_rate": 0.5, "task_relevant_rate": 0.25,
        "prep_mean_s": 23.0, "joint_error_max_mm": 1.9, "command": "cellctl bench cell --cell logs",
    }  # fmt: skip
    m = bench_measured([a, b, logs])
    assert m["measured"]["tools_success_overall"] == pytest.approx((112 + 10) / 250)
    assert m["measured"]["tools_tct_A_s"] == pytest.approx(5.0)  # paper 001's sense
    assert m["measured"]["tools_tct_B_s"] is None  # a bench without it: no number
    assert m["measured"]["logs_joint_fit_m"] == pytest.approx(1.9e-3)
    table = readme_results_table([m, {"measured": {}}])
    row = next(r for r in table.splitlines() if "scenario B (cluttered)" in r)
    assert "20.0 %" in row
    assert "`cellctl bench cell --cell tools --scenario B`" in row
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{BEGIN}\nold\n{END}\nafter\n", encoding="utf-8")
    replace_results_block(readme, table)
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("# x\n\nbefore\n")
    assert text.endswith(f"{END}\nafter\n")
    assert "old" not in text
    assert table in text
    (tmp_path / "bare.md").write_text("no markers\n", encoding="utf-8")
    with pytest.raises(ValueError, match="results:begin"):
        replace_results_block(tmp_path / "bare.md", table)
    # One cell's bench updates its rows; the other cell's rows keep their numbers.
    # Two benches of one scenario are one row: pooled, both commands named.
    b2 = {**b, "trials": 50, "success_rate": 0.4, "command": "cellctl bench cell --seed 9"}
    b["tct_paper_s"], b2["tct_paper_s"] = [4.0], [6.0, 8.0]
    pooled = bench_measured([a, b, b2])
    assert pooled["measured"]["tools_success_B"] == pytest.approx(30 / 100)
    assert pooled["measured"]["tools_tct_B_s"] == pytest.approx(6.0)
    assert pooled["commands"]["tools_success_B"] == (
        "`cellctl bench cell --cell tools --scenario B` + `cellctl bench cell --seed 9`"
    )
    tools_only = readme_results_table([bench_measured([a])])
    replace_results_block(readme, tools_only, keep_unmeasured=True)
    text = readme.read_text(encoding="utf-8")
    logs_row = next(r for r in text.splitlines() if r.startswith("| logs: stable grasp"))
    assert "50.0 %" in logs_row
    assert "`cellctl bench cell --cell logs`" in logs_row
    tct_row = next(r for r in text.splitlines() if "scenario A (mean" in r)
    assert "5.00 s" in tct_row


def test_a_run_through_ground_truth_masks_says_so(tools_run: CellRun, tmp_path: Path) -> None:
    """A run whose start line says it saw through the simulator's masks: the summary
    names that source and the page says it in words, above the sources table."""
    run = tmp_path / "run"
    shutil.copytree(tools_run.run_dir, run, ignore=shutil.ignore_patterns("report", "*.sock"))
    line = {
        "event": "run_started",
        "ts": "2026-12-23T10:00:00Z",
        "sources": {"perception": "ground_truth: masks + measured depth via T_base_cam"},
    }
    with (run / "logs" / "cellctl.jsonl").open("a") as fh:
        fh.write(json.dumps(line) + "\n")
    res = _report(run, "--out", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert any(p.startswith("ground_truth") for p in s["perception_source"])
    assert "simulator's ground-truth masks" in (tmp_path / "out" / "index.html").read_text()
