"""``cellctl report``: what a run left behind, as numbers beside the papers' figures.

Reads only what a run leaves: ``jobs.sqlite`` (opened read-only), the JSON-lines logs
(current and rotated), optional ``bench/*.json`` and the perception eval outputs (PR
curve PNGs, metrics JSON) beside the weights. ``analyse`` turns them into an
``Analysis`` (series for the plots and the ``summary`` dict written as
``summary.json``); ``report.build.build_report`` also draws the plots
(``report.plots``) and writes ``index.html``. ``readme_results_table`` turns one or more
summaries into the Markdown table of measured numbers beside the papers' for the README.

Broken input (no run directory, an unreadable job store, nothing to report) raises
``ReportError`` naming the path; a crashed run, a malformed log line or a missing
optional source is a note in the report, never an error.
"""

from __future__ import annotations

import datetime as dt
import json
import sqlite3
import statistics
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from common.errors import ReportError
from controller.tail import read_existing

SCHEMA = "cellctl-report/1"
STATUSES = ("done", "skipped", "failed", "pending", "active")
TOOL_CLASSES = ("drill", "hammer", "pliers", "screwdriver", "wrench")

# Paper 001 (tool sorting), Table 20 / section 3.4 / abstract; paper 000 (log milling).
PAPER_TOOLS = {
    "success_A": 0.952,
    "success_B": 0.884,
    "success_overall": 0.918,
    "tct_A_s": 4.12,
    "tct_B_s": 4.94,
    "map50": 0.936,
    "map50_95": 0.687,
    "fps": 105.0,
    "localisation_err_m": 1.03e-3,
    "coordinate_drift_rate": 0.020,
    "slip_rate": 0.021,
}
PAPER_LOGS = {
    "precision": 0.97,
    "recall": 0.94,
    "f1": 0.93,
    "stable_grasp": 0.71,
    "task_relevant_grasp": 0.65,
    "preparation_s": 8 * 60.0,
    "joint_fit_m": 0.5e-3,
}

# Paper 001 Figure 40 failure modes from our fault causes; anything else is "other".
PAPER_MODES = {
    "perception_miss": "perception interference",
    "coordinate_drift": "coordinate drift",
    "slip": "dynamic slippage",
}
MODE_ORDER = ("perception interference", "coordinate drift", "dynamic slippage", "other")


@dataclass(frozen=True)
class ReportConfig:
    """What to read and how much to draw."""

    log_dir: Path | None = None  # default RUN_DIR/logs
    weights_dir: Path | None = None  # default perception/weights of this checkout
    bench_dir: Path | None = None  # `cellctl bench ... --json` files; default RUN_DIR/bench
    timeline_jobs: int = 12  # the last N jobs on the state timeline
    joint_tolerance_m: float = 0.5e-3  # paper 000: joints fit within ±0.5 mm
    pareto_objectives: tuple[int, int] = (3, 5)  # f4 dynamic displacement, f6 torque
    dpi: int = 110


@dataclass(frozen=True)
class Job:
    """One row of the job store (or one ``job_done`` line when there is no store)."""

    id: int
    cell: str
    label: str
    status: str
    attempts: int
    cycle_time_s: float | None
    grasp_used: str | None
    scenario: str | None
    hint: Mapping[str, Any]
    result: Mapping[str, Any]


@dataclass(frozen=True)
class Segment:
    """One stay in a state: entered at ``start_s``, left at ``end_s`` (epoch seconds)."""

    state: str
    job: int | None
    start_s: float
    end_s: float


@dataclass(frozen=True)
class RunData:
    """Everything read from a run directory, before analysis."""

    run_dir: Path
    job_store: Path | None
    jobs: tuple[Job, ...]
    candidates: Mapping[int, tuple[dict[str, Any], ...]]
    records: tuple[dict[str, Any], ...]
    log_files: tuple[Path, ...]
    unparsed_lines: int
    bench: Mapping[str, Mapping[str, float]]
    perception_images: tuple[Path, ...]
    perception_metrics: Mapping[str, Mapping[str, Any]]
    notes: tuple[str, ...]


@dataclass
class Analysis:
    """Series for the plots and the summary dict (``summary.json``)."""

    data: RunData
    cell: str | None
    tct_by_class: dict[str, list[float]] = field(default_factory=dict)
    tct_by_scenario: dict[str, list[float]] = field(default_factory=dict)
    status_by_class: dict[str, dict[str, int]] = field(default_factory=dict)
    causes: Counter[str] = field(default_factory=Counter)
    actions: Counter[str] = field(default_factory=Counter)
    visits: Counter[str] = field(default_factory=Counter)
    fired: Counter[tuple[str, str]] = field(default_factory=Counter)
    segments: list[Segment] = field(default_factory=list)
    pareto_job: int | None = None
    summary: dict[str, Any] = field(default_factory=dict)


# -- reading ---------------------------------------------------------------------------


def parse_ts(text: Any) -> float | None:
    """Epoch seconds of an ISO 8601 log time (UTC if it has no zone), or None."""
    try:
        t = dt.datetime.fromisoformat(str(text).replace("Z", "+00:00"))
    except ValueError:
        return None
    return (t if t.tzinfo else t.replace(tzinfo=dt.UTC)).timestamp()


def _connect_ro(path: Path) -> sqlite3.Connection:
    """Read-only; ``immutable`` where the directory does not let SQLite open the WAL."""
    uri = path.resolve().as_uri()
    try:
        conn = sqlite3.connect(f"{uri}?mode=ro", uri=True)
        conn.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
    except sqlite3.OperationalError:
        conn = sqlite3.connect(f"{uri}?immutable=1", uri=True)
    return conn


def _json_obj(text: Any) -> dict[str, Any]:
    try:
        v = json.loads(text) if isinstance(text, str) else {}
    except json.JSONDecodeError:
        return {}
    return v if isinstance(v, dict) else {}


def _scenario(hint: Mapping[str, Any], result: Mapping[str, Any]) -> str | None:
    v = result.get("scenario", hint.get("scenario"))
    return str(v) if v not in (None, "") else None


def read_jobs(path: Path) -> tuple[tuple[Job, ...], dict[int, tuple[dict[str, Any], ...]]]:
    """Jobs and grasp candidates of a job store, without ever writing to it."""
    try:
        conn = _connect_ro(path)
        try:
            conn.row_factory = sqlite3.Row
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master")}
            if "jobs" not in tables:
                raise ReportError(path, "not a cellctl job store (no jobs table)")
            rows = conn.execute("SELECT * FROM jobs ORDER BY id").fetchall()
            cand_rows = (
                conn.execute(
                    "SELECT job_id, candidate_json FROM grasp_candidates ORDER BY job_id, rank"
                ).fetchall()
                if "grasp_candidates" in tables
                else []
            )
        finally:
            conn.close()
    except sqlite3.DatabaseError as exc:
        raise ReportError(path, f"cannot read job store ({exc})") from None
    jobs = []
    for r in rows:
        d = dict(r)
        hint, result = _json_obj(d.get("hint_json")), _json_obj(d.get("result_json"))
        cyc = d.get("cycle_time_s")
        jobs.append(
            Job(
                id=int(d["id"]),
                cell=str(d.get("cell") or ""),
                label=str(d.get("label") or "?"),
                status=str(d.get("status") or "pending"),
                attempts=int(d.get("attempts") or 0),
                cycle_time_s=float(cyc) if isinstance(cyc, int | float) else None,
                grasp_used=d.get("grasp_used"),
                scenario=_scenario(hint, result),
                hint=hint,
                result=result,
            )
        )
    cands: dict[int, list[dict[str, Any]]] = {}
    for job_id, text in cand_rows:
        try:
            v = json.loads(text)
        except (TypeError, json.JSONDecodeError):
            continue
        rows_v = v if isinstance(v, list) else [v]
        cands.setdefault(int(job_id), []).extend(c for c in rows_v if isinstance(c, dict))
    return tuple(jobs), {k: tuple(v) for k, v in cands.items()}


def _flatten(obj: Any, prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(obj, list):  # `bench perception` lists its models: models.0.fps
        for i, v in enumerate(obj):
            out.update(_flatten(v, f"{prefix}{i}."))
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        out[prefix[:-1]] = float(obj)
    return out


def read_bench(folder: Path) -> tuple[dict[str, dict[str, float]], list[str]]:
    """Numeric fields of every ``*.json`` in ``folder`` (nested keys dotted)."""
    out: dict[str, dict[str, float]] = {}
    notes: list[str] = []
    for p in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            out[p.stem] = _flatten(json.loads(p.read_text(encoding="utf-8")))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            notes.append(f"bench file {p} skipped: {exc}")
    return out, notes


def read_perception(folders: Iterable[Path]) -> tuple[list[Path], dict[str, dict[str, Any]]]:
    """PR-curve PNGs and metrics/eval JSON of the shipped models."""
    images: list[Path] = []
    metrics: dict[str, dict[str, Any]] = {}
    for f in folders:
        if not f.is_dir():
            continue
        images.extend(sorted(f.glob("*PR*.png")))
        # eval_<split>.json as `cellctl eval` writes it, <model>_eval_<split>.json as
        # shipped beside the weights (the held-out file sorts before the test split's)
        for p in sorted({*f.glob("metrics*.json"), *f.glob("*eval_*.json")}):
            try:
                v = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                continue
            if isinstance(v, dict):
                metrics[p.name] = v
    return images, metrics


def load_run(run_dir: Path, config: ReportConfig | None = None) -> RunData:
    """Read a run directory; ``ReportError`` if there is nothing usable in it."""
    cfg = config or ReportConfig()
    if not run_dir.is_dir():
        raise ReportError(run_dir, "no such run directory")
    notes: list[str] = []
    store = run_dir / "jobs.sqlite"
    jobs: tuple[Job, ...] = ()
    cands: dict[int, tuple[dict[str, Any], ...]] = {}
    if store.is_file():
        jobs, cands = read_jobs(store)
    else:
        notes.append(f"no job store at {store}; job numbers come from the logs")
    log_dir = cfg.log_dir or run_dir / "logs"
    log_path = log_dir / "cellctl.jsonl"
    files = sorted(log_dir.glob("cellctl.jsonl*")) if log_dir.is_dir() else []
    try:
        records = tuple(read_existing(log_path))
    except OSError as exc:
        raise ReportError(log_path, f"cannot read log ({exc})") from None
    unparsed = sum(1 for r in records if r.get("event") == "unparsed_log_line")
    records = tuple(r for r in records if r.get("event") != "unparsed_log_line")
    if unparsed:
        notes.append(f"{unparsed} malformed log line(s) in {log_dir} skipped")
    if not records:
        notes.append(f"no log records in {log_dir}")
    if not store.is_file() and not records:
        raise ReportError(
            run_dir, f"nothing to report: no jobs.sqlite and no log lines in {log_dir}"
        )
    if not jobs and records:
        jobs = _jobs_from_logs(records)
    run_scen = {
        str(r["scenario"]) for r in records if r.get("event") == "run_started" and r.get("scenario")
    }
    if len(run_scen) == 1:  # one scenario for the whole run: jobs without their own get it
        only = run_scen.pop()
        jobs = tuple(j if j.scenario else replace(j, scenario=only) for j in jobs)
    bench, bench_notes = read_bench(cfg.bench_dir or run_dir / "bench")
    notes.extend(bench_notes)
    wdir = cfg.weights_dir or Path(__file__).resolve().parents[1] / "perception" / "weights"
    images, metrics = read_perception([wdir, run_dir / "perception", run_dir / "eval"])
    return RunData(
        run_dir=run_dir,
        job_store=store if store.is_file() else None,
        jobs=jobs,
        candidates=cands,
        records=records,
        log_files=tuple(files),
        unparsed_lines=unparsed,
        bench=bench,
        perception_images=tuple(images),
        perception_metrics=metrics,
        notes=tuple(notes),
    )


def _jobs_from_logs(records: Sequence[Mapping[str, Any]]) -> tuple[Job, ...]:
    """Done jobs from ``job_done`` lines, when the run has no job store."""
    out = []
    for r in records:
        if r.get("event") != "job_done" or not isinstance(r.get("job_id"), int):
            continue
        cyc = r.get("cycle_time_s")
        out.append(
            Job(
                int(r["job_id"]),
                "",
                str(r.get("label") or "?"),
                "done",
                1,
                float(cyc) if isinstance(cyc, int | float) else None,
                None,
                None,
                {},
                {"milling_error_mm": r.get("milling_error_mm") or {}},
            )
        )
    return tuple(out)


# -- analysis --------------------------------------------------------------------------


def _int(v: Any) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def state_segments(
    records: Sequence[Mapping[str, Any]],
) -> tuple[list[Segment], Counter[tuple[str, str]]]:
    """Stays per state from ``state_entered`` lines, and the transitions fired between them.

    A stay ends when the next state is entered, or at the process's last line (a new
    ``run_started`` is a new process: no transition is counted across it). A ``Perceive``
    stay logged before its job was bound belongs to the job of the stay after it.
    """
    raw: list[tuple[str, int | None, float, float]] = []
    fired: Counter[tuple[str, str]] = Counter()
    cur: tuple[str, int | None, float] | None = None
    last_ts: float | None = None
    for r in records:
        ts = parse_ts(r.get("ts"))
        if ts is None:
            continue
        ev = r.get("event")
        if ev == "run_started" and cur is not None:
            raw.append((*cur, last_ts if last_ts is not None else cur[2]))
            cur = None
        if ev == "state_entered":
            st = str(r.get("state") or "?")
            if cur is not None:
                raw.append((*cur, ts))
                fired[(cur[0], st)] += 1
            cur = (st, _int(r.get("job")), ts)
        last_ts = ts
    if cur is not None:
        raw.append((*cur, last_ts if last_ts is not None else cur[2]))
    segs = []
    for i, (st, job, t0, t1) in enumerate(raw):
        owner = job
        if owner is None and st == "Perceive" and i + 1 < len(raw) and raw[i + 1][2] == t1:
            owner = raw[i + 1][1]
        segs.append(Segment(st, owner, t0, max(t1, t0)))
    return segs, fired


def _stats(xs: Sequence[float]) -> dict[str, float] | None:
    if not xs:
        return None
    s = sorted(xs)
    q = statistics.quantiles(s, n=4, method="inclusive") if len(s) > 1 else [s[0]] * 3
    return {
        "n": float(len(s)),
        "mean": statistics.fmean(s),
        "median": statistics.median(s),
        "min": s[0],
        "max": s[-1],
        "p25": q[0],
        "p75": q[2],
        "std": statistics.pstdev(s),
    }


def _rates(jobs: Sequence[Job]) -> dict[str, Any]:
    c = Counter(j.status for j in jobs)
    closed = c["done"] + c["skipped"] + c["failed"]
    att_closed = sum(j.attempts for j in jobs if j.status in ("done", "skipped", "failed"))
    return {
        "jobs": len(jobs),
        **{s: c[s] for s in STATUSES},
        "attempts": sum(j.attempts for j in jobs),
        "success_rate": c["done"] / closed if closed else None,
        "success_per_attempt": c["done"] / att_closed if att_closed else None,
    }


def _cell_kind(data: RunData) -> str | None:
    kinds = Counter(j.cell for j in data.jobs if j.cell in ("tools", "logs"))
    if kinds:
        return kinds.most_common(1)[0][0]
    states = {str(r.get("state") or "") for r in data.records}
    if any(s.startswith("Work_Mill") for s in states):
        return "logs"
    if any(j.label in TOOL_CLASSES for j in data.jobs):
        return "tools"
    names = " ".join(str(r.get("cell") or "") for r in data.records[:50]).lower()
    return "logs" if "log" in names else "tools" if "tool" in names else None


def _perception(metrics: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Overall P/R/F1/mAP of the tools detector and the logs segmenter, by file."""
    out: dict[str, dict[str, Any]] = {}
    for name, m in metrics.items():
        flat = _flatten(m)
        box = m.get("box")
        per_class = box.get("per_class") if isinstance(box, Mapping) else None
        rows = per_class if isinstance(per_class, list) else []
        classes = {str(c.get("class")) for c in rows if isinstance(c, dict)}
        is_logs = "mask" in m or "log" in name.lower()
        kind = "tools" if classes & set(TOOL_CLASSES) or "tool" in name.lower() else None
        kind = kind or ("logs" if is_logs else "tools")
        pre = "mask.overall." if kind == "logs" and "mask" in m else "box.overall."

        def pick(key: str, pre: str = pre, flat: dict[str, float] = flat) -> float | None:
            return flat.get(pre + key, flat.get(key))

        keys = ("precision", "recall", "f1", "map50", "map50_95")
        out.setdefault(kind, {"file": name, "flip_tta": m.get("flip_tta") is True,
                              **{k: pick(k) for k in keys}})  # fmt: skip
    return out


# The README rows read from the shipped models' metrics files, per model kind.
_PERCEPTION_ROWS = (("tools", ("map50", "map50_95")), ("logs", ("precision", "recall", "f1")))


def _eval_command(p: Mapping[str, Any]) -> str:
    """The eval command of a shipped model's metrics file, with the flag it ran with."""
    flag = " --flip-tta" if p.get("flip_tta") else ""
    return f"`cellctl eval --weights W --data D --out E --json{flag}` ({p['file']})"


def _bench_pick(bench: Mapping[str, Mapping[str, float]], test: Any) -> tuple[str, float] | None:
    for fname, fields in bench.items():
        for k, v in fields.items():
            if test(k.lower()):
                return f"{fname}:{k}", v
    return None


def analyse(data: RunData, config: ReportConfig | None = None) -> Analysis:
    """The numbers and series of a run."""
    cfg = config or ReportConfig()
    a = Analysis(data, _cell_kind(data))
    for j in data.jobs:
        counts = a.status_by_class.setdefault(j.label, dict.fromkeys(STATUSES, 0))
        counts[j.status] = counts.get(j.status, 0) + 1
        if j.status == "done" and j.cycle_time_s is not None:
            a.tct_by_class.setdefault(j.label, []).append(j.cycle_time_s)
            if j.scenario:
                a.tct_by_scenario.setdefault(j.scenario, []).append(j.cycle_time_s)
    milling: dict[int, dict[str, float]] = {}
    run_summaries = []
    for r in data.records:
        ev = r.get("event")
        if ev == "fault_raised":
            a.causes[str(r.get("cause") or "unknown")] += 1
        elif ev == "recovery_diagnosed":
            a.actions[str(r.get("action") or "unknown")] += 1
        elif ev == "state_entered":
            a.visits[str(r.get("state") or "?")] += 1
        elif ev == "job_done" and isinstance(r.get("milling_error_mm"), dict):
            jid = _int(r.get("job_id"))
            if jid is not None:
                milling[jid] = {
                    str(k): float(v)
                    for k, v in r["milling_error_mm"].items()
                    if isinstance(v, int | float)
                }
        elif ev == "run_summary":
            run_summaries.append({k: v for k, v in r.items() if k not in ("level", "event")})
    a.segments, a.fired = state_segments(data.records)
    with_cands = [j for j in data.jobs if data.candidates.get(j.id)]
    done_cands = [j for j in with_cands if j.status == "done"]
    if with_cands:
        a.pareto_job = (done_cands or with_cands)[-1].id
    a.summary = _summary(a, cfg, milling, run_summaries)
    return a


def chosen_candidate(cands: Sequence[Mapping[str, Any]], grasp_used: str | None) -> int | None:
    """Index of the grasp used: ``…<rank>`` in ``grasp_used``, else the best feasible."""
    if grasp_used:
        digits = "".join(ch for ch in grasp_used.split(":")[-1] if ch.isdigit())
        if digits and int(digits) < len(cands) and any(ch.isdigit() for ch in grasp_used[-1:]):
            return int(digits)
    feas = [i for i, c in enumerate(cands) if c.get("feasible")]
    if not feas:
        return None
    return min(feas, key=lambda i: float(cands[i].get("score", float("inf"))))


def _summary(
    a: Analysis,
    cfg: ReportConfig,
    milling: Mapping[int, Mapping[str, float]],
    run_summaries: list[dict[str, Any]],
) -> dict[str, Any]:
    data = a.data
    jobs = data.jobs
    by_label: dict[str, list[Job]] = {}
    by_scen: dict[str, list[Job]] = {}
    for j in jobs:
        by_label.setdefault(j.label, []).append(j)
        if j.scenario:
            by_scen.setdefault(j.scenario, []).append(j)
    overall = _rates(jobs)
    attempts = overall["attempts"]
    modes: Counter[str] = Counter()
    for cause, n in a.causes.items():
        modes[PAPER_MODES.get(cause, "other")] += n
    grasp_attempts = a.visits.get("Grasp_Close", 0)
    lifted = sum(n for (s, d), n in a.fired.items() if s == "Grasp_Lift" and d.startswith("Work"))
    tol_mm = cfg.joint_tolerance_m * 1e3
    done_ids = {j.id for j in jobs if j.status == "done"}
    within = [
        jid
        for jid, errs in milling.items()
        if jid in done_ids and errs and all(abs(e) <= tol_mm for e in errs.values())
    ]
    all_err = [abs(e) for errs in milling.values() for e in errs.values()]
    prep: dict[str, float] = {}
    first: dict[int, float] = {}
    for s in a.segments:
        if s.job is None:
            continue
        first.setdefault(s.job, s.start_s)
        if s.state.startswith("Work") and str(s.job) not in prep:
            prep[str(s.job)] = s.start_s - first[s.job]
    logs_cell = a.cell == "logs"
    measured: dict[str, float | None] = dict.fromkeys(
        [f"tools_{k}" for k in PAPER_TOOLS] + [f"logs_{k}" for k in PAPER_LOGS]
    )
    if a.cell == "tools":
        measured["tools_success_overall"] = overall["success_per_attempt"]
        for sc in ("A", "B"):
            if sc in by_scen:
                measured[f"tools_success_{sc}"] = _rates(by_scen[sc])["success_per_attempt"]
            st = _stats(a.tct_by_scenario.get(sc, []))
            measured[f"tools_tct_{sc}_s"] = st["mean"] if st else None
        all_tct = _stats([x for xs in a.tct_by_class.values() for x in xs])
        measured["tools_tct_all_s"] = all_tct["mean"] if all_tct else None
        if attempts:
            measured["tools_coordinate_drift_rate"] = a.causes["coordinate_drift"] / attempts
            measured["tools_slip_rate"] = a.causes["slip"] / attempts
    if logs_cell and grasp_attempts:
        measured["logs_stable_grasp"] = lifted / grasp_attempts
        measured["logs_task_relevant_grasp"] = len(within) / grasp_attempts
    if logs_cell and prep:
        measured["logs_preparation_s"] = statistics.fmean(prep.values())
    if logs_cell and all_err:
        measured["logs_joint_fit_m"] = max(all_err) * 1e-3
    perception = _perception(data.perception_metrics)
    for kind, keys in _PERCEPTION_ROWS:
        for k in keys:
            measured[f"{kind}_{k}"] = perception.get(kind, {}).get(k)
    fps = _bench_pick(data.bench, lambda k: k == "fps" or k.endswith(".fps"))
    # The localiser's own error (paper 001's 1.03 mm), not a profile's prefixed one (the
    # bed profile's ``bed_mean_euclidean_err_m``, which sorts first).
    loc = _bench_pick(
        data.bench, lambda k: k == "mean_euclidean_err_m" or k.endswith(".mean_euclidean_err_m")
    )
    measured["tools_fps"] = fps[1] if fps else None
    measured["tools_localisation_err_m"] = loc[1] if loc else None
    return {
        "schema": SCHEMA,
        "run_dir": str(data.run_dir),
        "generated": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "cell": a.cell,
        "cell_name": next((r.get("cell") for r in data.records if r.get("cell")), None),
        # What the run saw with, from its run_started lines: "model: ..." or, when the
        # simulator's masks were used (a debugging switch), "ground_truth: ...".
        "perception_source": sorted(
            {
                str(r["sources"].get("perception"))
                for r in data.records
                if r.get("event") == "run_started"
                and isinstance(r.get("sources"), dict)
                and r["sources"].get("perception")
            }
        ),
        "sources": {
            "job_store": str(data.job_store) if data.job_store else None,
            "log_files": [str(p) for p in data.log_files],
            "log_records": len(data.records),
            "unparsed_log_lines": data.unparsed_lines,
            "bench_files": sorted(data.bench),
            "perception_files": sorted(data.perception_metrics)
            + [p.name for p in data.perception_images],
        },
        "jobs": {
            **overall,
            "per_class": {k: _rates(v) for k, v in sorted(by_label.items())},
            "per_scenario": {k: _rates(v) for k, v in sorted(by_scen.items())},
        },
        "tct_s": {
            "overall": _stats([x for xs in a.tct_by_class.values() for x in xs]),
            "per_class": {k: _stats(v) for k, v in sorted(a.tct_by_class.items())},
            "per_scenario": {k: _stats(v) for k, v in sorted(a.tct_by_scenario.items())},
        },
        "faults": {
            "total": sum(a.causes.values()),
            "by_cause": dict(sorted(a.causes.items())),
            "by_paper_mode": {m: modes.get(m, 0) for m in MODE_ORDER},
            "per_attempt": {m: modes.get(m, 0) / attempts for m in MODE_ORDER}
            if attempts
            else None,
        },
        "recoveries": {
            "total": sum(a.actions.values()),
            "by_action": dict(sorted(a.actions.items())),
        },
        "visits": dict(sorted(a.visits.items())),
        "transitions_fired": [
            {"source": s, "dest": d, "count": n} for (s, d), n in sorted(a.fired.items())
        ],
        "grasp": {
            "attempts": grasp_attempts,
            "lifted": lifted,
            "stable_rate": lifted / grasp_attempts if grasp_attempts else None,
            "task_relevant": len(within) if logs_cell else None,
            "task_relevant_rate": len(within) / grasp_attempts
            if logs_cell and grasp_attempts
            else None,
            "joint_tolerance_m": cfg.joint_tolerance_m,
        },
        "preparation_s": {
            "per_job": prep,
            "mean": statistics.fmean(prep.values()) if prep else None,
        }
        if logs_cell
        else None,
        "milling_error_mm": {
            "n": len(all_err),
            "max_abs": max(all_err) if all_err else None,
            "mean_abs": statistics.fmean(all_err) if all_err else None,
        },
        "perception": perception,
        # The perception rows' commands: the file each was read from, and its eval flags.
        "commands": {
            f"{kind}_{k}": _eval_command(perception[kind])
            for kind, keys in _PERCEPTION_ROWS
            if kind in perception
            for k in keys
        },
        "bench": {k: dict(v) for k, v in sorted(data.bench.items())},
        "bench_picked": {"fps": fps[0] if fps else None, "localisation": loc[0] if loc else None},
        "run_summaries": run_summaries,
        "measured": measured,
        "paper": {"tools": PAPER_TOOLS, "logs": PAPER_LOGS},
        "notes": list(data.notes),
    }


# -- README table ----------------------------------------------------------------------

_RUN_T = "`cellctl run --sim --config config/tool_sorting.toml --run-dir R && cellctl report R`"
_RUN_L = "`cellctl run --sim --config config/log_milling.toml --run-dir R && cellctl report R`"
_EVAL = "`cellctl eval --weights W --data D --out E --json` (E/eval_*.json)"
_ROWS: tuple[tuple[str, str, str, str, str], ...] = (
    # key, metric, paper, unit, command
    (
        "tools_success_A",
        "tools: grasp success, scenario A (isolated), per attempt",
        "95.2 %",
        "%",
        _RUN_T,
    ),
    (
        "tools_success_B",
        "tools: grasp success, scenario B (cluttered), per attempt",
        "88.4 %",
        "%",
        _RUN_T,
    ),
    ("tools_success_overall", "tools: grasp success, overall, per attempt", "91.8 %", "%", _RUN_T),
    (
        "tools_tct_A_s",
        "tools: task completion time, scenario A (mean, paper's sense)",
        "4.12 s",
        "s",
        _RUN_T,
    ),
    (
        "tools_tct_B_s",
        "tools: task completion time, scenario B (mean, paper's sense)",
        "4.94 s",
        "s",
        _RUN_T,
    ),
    ("tools_tct_all_s", "tools: task completion time, all (mean, paper's sense)", "–", "s", _RUN_T),
    ("tools_map50", "tools: mAP@0.5", "93.6 %", "%", _EVAL),
    ("tools_map50_95", "tools: mAP@0.5:0.95", "68.7 %", "%", _EVAL),
    ("tools_fps", "tools: detector FPS", "105 (RTX 3090)", "fps", "`R/bench/*.json` field `*fps*`"),
    (
        "tools_localisation_err_m",
        "tools: localisation error (mean Euclidean)",
        "1.03 mm",
        "mm",
        "`cellctl bench localize --json` (its last line as R/bench/localize.json)",
    ),
    ("logs_precision", "logs: segmentation precision", "97 %", "%", _EVAL),
    ("logs_recall", "logs: segmentation recall", "94 %", "%", _EVAL),
    ("logs_f1", "logs: segmentation F1", "93 %", "%", _EVAL),
    (
        "logs_stable_grasp",
        "logs: stable grasp rate (held through milling, no slip or drift)",
        "71 %",
        "%",
        _RUN_L,
    ),
    (
        "logs_task_relevant_grasp",
        "logs: task-relevant grasp rate (every joint within ±0.5 mm, no collision)",
        "65 %",
        "%",
        _RUN_L,
    ),
    (
        "logs_preparation_s",
        "logs: preparation time per log (recognition, registration, grasp choice, grasp)",
        "8 min",
        "min",
        _RUN_L,
    ),
    ("logs_joint_fit_m", "logs: joint fit (max milling error)", "±0.5 mm", "mm", _RUN_L),
)


def _fmt(v: float | None, unit: str) -> str:
    if v is None:
        return "–"
    if unit == "%":
        return f"{100 * v:.1f} %"
    if unit == "mm":
        return f"{1e3 * v:.2f} mm"
    if unit == "min":
        return f"{v / 60:.1f} min" if v >= 60 else f"{v:.2f} s"
    if unit == "fps":
        return f"{v:.1f}"
    return f"{v:.2f} s" if v >= 0.1 else f"{1e3 * v:.1f} ms"


def _successes(bench: Mapping[str, Any]) -> int:
    """A tool bench's successful trials."""
    return round(float(bench["success_rate"]) * int(bench["trials"]))


def _paper_tct(bench: Mapping[str, Any]) -> list[float]:
    """A tool bench's task times in paper 001's sense (target chosen to release over the
    bin, no hold); a bench from before ``bench.timing`` has none: no number rather than
    another sense."""
    return [float(x) for x in bench.get("tct_paper_s") or []]


def bench_measured(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A summary-like ``{"measured", "commands"}`` from ``cellctl bench cell`` results
    (their ``bench.json``): success per scenario and overall, mean TCT, the log cell's
    grasp rates, preparation time and joint fit; each row's command is the bench's own."""
    measured: dict[str, float | None] = {}
    commands: dict[str, str] = {}
    ok = trials = 0
    tct_all: list[float] = []
    tools_cmds: list[str] = []
    # Several benches of one scenario are pooled (successes over trials, every trial's
    # time), never the last one alone: a row is all the runs it names.
    by_scen: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        cmd = f"`{r.get('command') or 'cellctl bench cell'}`"
        if r.get("cell") == "tools" and r.get("trials"):
            by_scen.setdefault(str(r.get("scenario")), []).append(r)
            ok += _successes(r)
            trials += int(r["trials"])
            tct_all += _paper_tct(r)
            tools_cmds.append(cmd)
        elif r.get("cell") == "logs" and r.get("logs"):
            for key, field_name in (
                ("logs_stable_grasp", "stable_grasp_rate"),
                ("logs_task_relevant_grasp", "task_relevant_rate"),
                ("logs_preparation_s", "prep_mean_s"),
            ):
                measured[key] = r.get(field_name)
                commands[key] = cmd
            err = r.get("joint_error_max_mm")
            measured["logs_joint_fit_m"] = None if err is None else float(err) * 1e-3
            commands["logs_joint_fit_m"] = cmd
    for sc, runs in by_scen.items():
        tct = [t for r in runs for t in _paper_tct(r)]
        timed = all(_paper_tct(r) for r in runs)
        measured[f"tools_success_{sc}"] = sum(map(_successes, runs)) / sum(
            int(r["trials"]) for r in runs
        )
        measured[f"tools_tct_{sc}_s"] = statistics.fmean(tct) if timed else None
        commands[f"tools_success_{sc}"] = commands[f"tools_tct_{sc}_s"] = " + ".join(
            f"`{r.get('command') or 'cellctl bench cell'}`" for r in runs
        )
    if trials:
        measured["tools_success_overall"] = ok / trials
        measured["tools_tct_all_s"] = statistics.fmean(tct_all) if tct_all else None
        commands["tools_success_overall"] = commands["tools_tct_all_s"] = " + ".join(tools_cmds)
    return {"measured": measured, "commands": commands}


def readme_results_table(summary: Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> str:
    """Markdown table of measured numbers beside the papers' ('–' where there is no data).

    ``summary`` is one ``summary.json`` dict or several (a tools run and a logs run, the
    ``bench_measured`` of benchmark results); a measured value is taken from the first
    summary that has it, with that summary's command for the row where it gives one.
    """
    summaries = [summary] if isinstance(summary, Mapping) else list(summary)
    lines = ["| metric | paper | measured | command |", "| --- | --- | --- | --- |"]
    for key, metric, paper, unit, default_command in _ROWS:
        src = next(
            (
                s
                for s in summaries
                if isinstance(s.get("measured"), Mapping) and s["measured"].get(key) is not None
            ),
            None,
        )
        value = None if src is None else src["measured"][key]
        command = (src or {}).get("commands", {}).get(key, default_command)
        cells = (metric, paper, _fmt(value, unit), command)
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"
