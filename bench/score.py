"""Scoring of ``cellctl bench cell``: the simulated world's verdict on each trial.

A tools trial is one tool on the bed: success when it lies in its own class's bin and its
job was booked done (after the 20 cm lift, the 5 s hold and the release), failures put in
paper 001's classes from what happened to it. A logs trial is one log: stable grasp and
task-relevant success as paper 000 counts them, joint-fit error and preparation time.
``aggregate`` folds the scenes into the numbers ``format_cell_bench`` prints.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import statistics
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from states.faults import LEFT_WITH_PICK, UNNAMED_LOAD, fault_origin

MATCH_RADIUS_M = 0.10  # a job's first perceived centre to a tool's start pose
FELL_OUT_Z_M = -0.05  # an object that ends this far below the bed's plane left the cell
FAILURE_CLASSES = (
    "perception interference",
    "coordinate drift",
    "dynamic slippage",
    "other",
)
_CAUSE_CLASS = {
    "perception_miss": "perception interference",
    "coordinate_drift": "coordinate drift",
    "slip": "dynamic slippage",
}
PREP_STATES = ("Perceive", "Plan", "Approach", "Grasp")
PAPER: dict[str, dict[str, float]] = {
    # paper 001 Table 20 and section 3.4.3 (mean TCT 4.12 s in A, 4.94 s in B)
    "tools": {"A": 0.952, "B": 0.884, "tct_A_s": 4.12, "tct_B_s": 4.94},
    "logs": {"stable": 0.71, "task_relevant": 0.65},
}


def _in_bin(T_list: Sequence[Sequence[float]], bin_spec: Mapping[str, Any]) -> bool:
    """Over the bin's floor and below its rim plus a tool's size (a drill may lean out)."""
    T = np.asarray(T_list, dtype=np.float64)
    x, y, _ = bin_spec["pose"]["xyz_m"]
    a = float(bin_spec["pose"]["rpy_rad"][2])
    size = bin_spec["size_m"]
    d = T[:2, 3] - np.array([x, y])
    c, s = math.cos(a), math.sin(a)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return bool(
        np.all(np.abs(local) <= np.asarray(size[:2]) / 2) and -0.01 < T[2, 3] < size[2] + 0.12
    )


def _bin_of(T_list: Sequence[Sequence[float]], bins: Mapping[str, Any]) -> str | None:
    return next((name for name, b in bins.items() if _in_bin(T_list, b)), None)


def cause_of(fault: str | None) -> str:
    """``"slip in Work_Transfer_Carry: ..."`` → ``slip`` (``states.faults.fault_origin``):
    for job records written before the store kept the cause (schema 1)."""
    return fault_origin(fault)[0]


def job_cause(job: Mapping[str, Any]) -> str:
    """The cause of a job record's last fault: its ``last_cause``, else read from the text
    of a record that has none (hand-built or written by schema 1)."""
    cause = job.get("last_cause")
    return str(cause) if cause else cause_of(job.get("last_fault"))


def _rebind_done_to_delivered(
    by_inst: dict[int, list[Mapping[str, Any]]],
    labels: Mapping[int, str],
    end: Mapping[int, Any],
    bins: Mapping[str, Any],
) -> None:
    """Jobs are bound to tools by where the job last saw its object and where each tool
    started; a tool pushed by a failed attempt (or dropped back by a slip) lies elsewhere,
    and the job that then delivers it is bound to whatever tool started near there. The
    world settles it: a done job whose bound tool is not in the job's bin (or is a
    second done job on a tool), while a tool of the job's class lies in that bin with no
    done job, delivered that tool."""
    landed = {i: _bin_of(end[i], bins) if i in end else None for i in labels}
    for i in sorted(by_inst):
        for j in list(by_inst[i]):
            # A job that did not deliver its bound tool, or a second done job on a tool:
            # the other tool of its class in its bin, with no done job, is the one it did.
            done_here = sum(1 for x in by_inst[i] if x["status"] == "done")
            if j["status"] != "done" or (landed[i] == j["label"] and done_here < 2):
                continue
            for k in sorted(labels):
                if (k != i and labels[k] == j["label"] and landed[k] == j["label"]
                        and not any(x["status"] == "done" for x in by_inst[k])):  # fmt: skip
                    by_inst[i].remove(j)
                    by_inst[k].append(j)
                    break


def _rebind_done_to_picks(
    by_inst: dict[int, list[Mapping[str, Any]]],
    jobs: Sequence[Mapping[str, Any]],
    hold_events: Sequence[Sequence[Any]],
    end: Mapping[int, Any],
    bins: Mapping[str, Any],
) -> None:
    """Where the world's holds say which object each pick delivered, a done job is the
    tool its pick held: the objects whose last hold ended (released, or dropped) with
    them in a bin, or released and fallen out of the cell (below its floor: a tool let
    go over its bin that bounced out over the rim, B57 scene 21308; not one dropped in
    the carry, B59 scene 21902), in the world's time order, are
    the done jobs in the order they were booked. Only where the two counts agree (else
    what is bound by place stands), for jobs keyed per frame (a rendered instance's key
    binds its job already), and only to a tool (a done job whose pick held a stone stays
    where its place put it: a second done job on the tool under the stone). A tool
    classed as another is delivered under a job of the other class, from where it lay,
    and the binding by place and class gave that job to a neighbour of that class (B38
    scene 15503: a screwdriver picked as pliers counted as lost, its job as a pliers'
    second)."""
    last: dict[int, int] = {}  # the events are in the world's time order
    for k, (kind, _robot, inst, *_) in enumerate(hold_events):
        if kind in ("released", "dropped") and inst is not None:
            last[int(inst)] = k
    released = {i for i, k in last.items() if hold_events[k][0] == "released"}
    picks = [i for t, i in sorted((t, i) for i, t in last.items())
             if i in end and (_bin_of(end[i], bins) is not None
                              or (i in released
                                  and float(np.asarray(end[i])[2, 3]) < FELL_OUT_Z_M))]  # fmt: skip
    done = sorted(
        (j for j in jobs if j["status"] == "done" and j.get("finished_ts") is not None),
        key=lambda j: float(j["finished_ts"]),
    )
    if not done or len(done) != len(picks):
        return
    if any(str(j.get("object_key") or "").isdigit() for j in done):
        return
    for j, inst in zip(done, picks, strict=True):
        if inst not in by_inst or j in by_inst[inst]:
            continue
        for held in by_inst.values():
            if j in held:
                held.remove(j)
        by_inst[inst].append(j)


def _rebind_left_with_pick(
    by_inst: dict[int, list[Mapping[str, Any]]],
    start: Mapping[int, Any],
    end: Mapping[int, Any],
) -> None:
    """A job the controller closed because its object left the bed with another pick
    (``LEFT_WITH_PICK``) is bound by where it last saw that object, which in a heap may
    be nearer a neighbour than the tool that left. Bound to a tool another job delivered,
    it is the nearest tool within ``MATCH_RADIUS_M`` of it that has no job and left where
    it lay (the one that did go with the pick)."""
    for i in sorted(by_inst):
        for j in list(by_inst[i]):
            note = str(j.get("last_fault") or "")
            p = j.get("hint", {}).get("p_base_m")
            if (j["status"] == "done" or not note.startswith(LEFT_WITH_PICK) or p is None
                    or not any(x["status"] == "done" for x in by_inst[i])):  # fmt: skip
                continue
            xy = np.asarray(p[:2], dtype=np.float64)
            gone = {
                k: float(np.linalg.norm(xy - s))
                for k, s in start.items()
                if not by_inst[k]
                and k in end
                and float(np.linalg.norm(np.asarray(end[k])[:2, 3] - s)) > MATCH_RADIUS_M
            }
            near = {k: d for k, d in gone.items() if d <= MATCH_RADIUS_M}
            if near:
                by_inst[i].remove(j)
                by_inst[min(near, key=near.__getitem__)].append(j)


def score_tool_scene(
    initial: Mapping[str, Any],
    final: Mapping[str, Any],
    bins: Mapping[str, Any],
    jobs: Sequence[Mapping[str, Any]],
    fault_counts: Mapping[int, Counter[str]],
) -> list[dict[str, Any]]:
    """One row per tool on the bed: class, success, failure class, TCT, recoveries.

    ``jobs``: the job store's rows (``JobRecord.as_dict``); ``fault_counts``: faults per
    job id (from the job events); ``initial``/``final``: the sim host's world states. A
    job whose object key is a rendered instance id (ground-truth masks) is that tool's;
    others (a detector's per-frame keys) are bound by where the job last saw its object.
    """
    labels = {int(k): str(v) for k, v in initial["labels"].items()}
    start = {int(k): np.asarray(v)[:2, 3] for k, v in initial["poses"].items() if int(k) in labels}
    end = {int(k): v for k, v in final["poses"].items()}
    events = [(kind, inst) for kind, _robot, inst, *_ in final.get("hold_events", [])]
    dropped = Counter(int(inst) for kind, inst in events if kind == "dropped" and inst is not None)
    # A tool the arm held was detected, though the job that held it may have gone on to
    # another tool (B53 scene 20505: a drill dropped off the bed in the carry, its job
    # then took the drill beside it).
    held = Counter(int(inst) for kind, inst in events if kind == "held" and inst is not None)
    by_inst: dict[int, list[Mapping[str, Any]]] = {i: [] for i in labels}
    unmatched_done: list[Mapping[str, Any]] = []
    for j in jobs:
        key = str(j.get("object_key") or "")
        if key.isdigit() and int(key) in by_inst:  # keyed by the rendered instance itself
            by_inst[int(key)].append(j)
            continue
        p = j.get("hint", {}).get("p_base_m")
        if p is None:
            continue
        d = {i: float(np.linalg.norm(np.asarray(p[:2]) - s)) for i, s in start.items()}
        i = min(d, key=d.__getitem__) if d else None
        if i is not None and d[i] <= MATCH_RADIUS_M:
            by_inst[i].append(j)
        elif j["status"] == "done":
            unmatched_done.append(j)
    # A done job bound to a tool that is not in its bin is first given the one of its class
    # that is; then a job opened after its tool was pushed from where it lay (its first
    # position far from the tool's start) is the tool of its class that lies in that
    # class's bin with no done job of its own.
    _rebind_done_to_delivered(by_inst, labels, end, bins)
    for j in unmatched_done:
        for i, label in sorted(labels.items()):
            if (label == j["label"] and i in end and _bin_of(end[i], bins) == label
                    and not any(x["status"] == "done" for x in by_inst[i])):  # fmt: skip
                by_inst[i].append(j)
                break
    _rebind_done_to_delivered(by_inst, labels, end, bins)
    _rebind_left_with_pick(by_inst, start, end)
    _rebind_done_to_picks(by_inst, jobs, final.get("hold_events") or (), end, bins)
    rows = []
    for i, label in sorted(labels.items()):
        js = by_inst[i]
        done = [j for j in js if j["status"] == "done"]
        landed = _bin_of(end[i], bins) if i in end else None
        ok = bool(done) and landed == label
        faults = Counter[str]()
        for j in js:
            faults.update(fault_counts.get(int(j["id"]), Counter()))
        if ok:
            failure = ""
        elif not js and not held[i]:
            failure = "perception interference"  # never detected
        elif landed is not None and landed != label:
            failure = "perception interference"  # classified as another tool
        elif dropped[i] or any(job_cause(j) == "slip" for j in js):
            failure = "dynamic slippage"
        else:
            causes = [job_cause(j) for j in js if j.get("last_fault")]
            last = causes[-1] if causes else ""
            failure = _CAUSE_CLASS.get(last, "other")
        rows.append(
            {
                "instance": i,
                "class": label,
                "success": ok,
                "failure": failure,
                "landed_in": landed,
                "jobs": len(js),
                "job_ids": [int(j["id"]) for j in js],
                "done_jobs": len(done),
                "tct_s": done[-1]["cycle_time_s"] if ok else None,
                "faults": dict(faults),
                "recovered": ok and sum(faults.values()) > 0,
            }
        )
    return rows


def job_ledger(
    rows: Sequence[Mapping[str, Any]],
    jobs: Sequence[Mapping[str, Any]],
    hold_events: Sequence[Sequence[Any]] | None = None,
) -> dict[str, int]:
    """Lost and duplicated jobs of a tool scene.

    Lost: a tool moved into a bin with no job for it (the work was done and no record
    says so), unless a done job that no tool claims explains it (a tool booked under
    another class, its job too far from where it lay to be matched by position).
    Duplicated: a tool booked done more than once that the arm also picked more than once
    (the world's ``held`` events); a second done job on a tool picked once carried
    something else (``done_on_other``: a stone lying on it). Without hold events every
    extra done job counts as a duplicate. Open: jobs left pending or active (a run that
    ended in ``Failed`` puts its job back to pending: kept for the next run, not lost).
    Unbooked: a tool in its own bin whose jobs were all closed otherwise (a controller
    killed between the release and the booking: the restarted one cannot find it again
    on the bed and skips the job, which says so).
    Weighed: a tool in a bin with no job that the book does account for, as an object no
    look named going into that bin (``UNNAMED_LOAD``: its release weighed more than the
    tools it booked), one such record per tool; it is not lost.
    Done off bin: a tool booked done that lies in no bin (B79 27309, B80 27502: a tool sent
    on to another bin bounced off its rim onto the floor): the book says delivered, the
    world does not.
    """
    open_jobs = sum(1 for j in jobs if j["status"] in ("pending", "active"))
    claimed = {int(i) for r in rows for i in r.get("job_ids", [])}
    spare_done = sum(1 for j in jobs if j["status"] == "done" and int(j["id"]) not in claimed)
    unnamed = Counter(
        str(j.get("hint", {}).get("into_bin"))
        for j in jobs
        if str(j.get("last_fault") or "").startswith(UNNAMED_LOAD)
    )
    jobless_in = Counter(
        str(r["landed_in"]) for r in rows if r["landed_in"] is not None and r["jobs"] == 0
    )
    weighed = sum(min(n, unnamed[b]) for b, n in jobless_in.items())
    jobless = sum(jobless_in.values()) - weighed
    unbooked = sum(
        1 for r in rows if r["landed_in"] == r["class"] and r["jobs"] and not r["done_jobs"]
    )
    if hold_events is None:
        dup = sum(max(int(r["done_jobs"]) - 1, 0) for r in rows)
        other = 0
    else:
        picked = Counter(int(e[2]) for e in hold_events if e[0] == "held" and e[2] is not None)
        dup = sum(max(min(int(r["done_jobs"]), picked[int(r["instance"])]) - 1, 0) for r in rows)
        other = sum(max(int(r["done_jobs"]) - max(picked[int(r["instance"])], 1), 0)
                    for r in rows)  # fmt: skip
    off_bin = sum(1 for r in rows if r["landed_in"] is None and r["done_jobs"])
    return {"lost": max(jobless - spare_done, 0), "duplicated": dup, "open": open_jobs,
            "unbooked": unbooked, "done_on_other": other, "weighed": weighed,
            "done_off_bin": off_bin}  # fmt: skip


def _iso_s(ts: str) -> float:
    from datetime import datetime

    return datetime.fromisoformat(ts.replace("Z", "+00:00")).timestamp()


def read_log_lines(log_dir: Path) -> list[dict[str, Any]]:
    """Every JSON line of a run's log files, oldest file first."""
    files = sorted(log_dir.glob("*.jsonl*"), key=lambda p: (-_backup_no(p), p.name))
    out = []
    for f in files:
        for line in f.read_text(encoding="utf-8", errors="replace").splitlines():
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
    return out


def _backup_no(p: Path) -> int:
    tail = p.name.rsplit(".", 1)[-1]
    return int(tail) if tail.isdigit() else 0


def score_log_jobs(
    lines: Sequence[Mapping[str, Any]], jobs: Sequence[Mapping[str, Any]], tolerance_mm: float
) -> list[dict[str, Any]]:
    """One row per log job: stable grasp, task-relevant success, joint errors, prep time."""
    by_job: dict[int, list[Mapping[str, Any]]] = {}
    for ln in lines:
        j = ln.get("job")
        if isinstance(j, int):
            by_job.setdefault(j, []).append(ln)
    rows = []
    for job in jobs:
        jl = by_job.get(int(job["id"]), [])
        entered = [(ln["state"], _iso_s(ln["ts"])) for ln in jl if ln["event"] == "state_entered"]
        presented = any(s.startswith("Work_Mill") for s, _ in entered)
        faults = [(ln.get("cause"), str(ln.get("from_state", ""))) for ln in jl
                  if ln["event"] == "fault_raised"]  # fmt: skip
        unstable = any(c in ("slip", "coordinate_drift") and fs.startswith("Work")
                       for c, fs in faults)  # fmt: skip
        errors = [float(ln["error_mm"]) for ln in jl if ln["event"] == "joint_milled"]
        collided = any(c == "collision_risk" for c, _ in faults)
        done = job["status"] == "done"
        prep = 0.0
        for (s, t), (_, t_next) in itertools.pairwise(entered):
            if s.split("_", 1)[0] in PREP_STATES:
                prep += t_next - t
        total = (entered[-1][1] - entered[0][1]) if len(entered) > 1 else None
        rows.append(
            {
                "job": int(job["id"]),
                "log": job.get("label"),
                "status": job["status"],
                "stable_grasp": presented and not unstable,
                "task_relevant": done
                and bool(errors)
                and max(errors) <= tolerance_mm
                and not collided,
                "joint_errors_mm": errors,
                "prep_s": round(prep, 3),
                "total_s": None if total is None else round(total, 3),
                "faults": [c for c, _ in faults],
            }
        )
    return rows


def log_ledger(
    lines: Sequence[Mapping[str, Any]], jobs: Sequence[Mapping[str, Any]]
) -> dict[str, int]:
    """The log cell's ledger: jobs left open, logs booked done more than once, and joints
    cut more than once (a ``joint_milled`` line per finished cut, across every job and
    restart of the same log; a cut a kill interrupted logs nothing and is run again)."""
    label_of = {int(j["id"]): str(j.get("label")) for j in jobs}
    cuts = Counter(
        (label_of.get(int(ln["job"]), "?"), str(ln.get("joint")))
        for ln in lines
        if ln.get("event") == "joint_milled" and isinstance(ln.get("job"), int)
    )
    done = Counter(str(j.get("label")) for j in jobs if j["status"] == "done")
    open_jobs = sum(1 for j in jobs if j["status"] in ("pending", "active"))
    return {"lost": open_jobs, "duplicated": sum(n - 1 for n in done.values() if n > 1),
            "open": open_jobs, "unbooked": 0,
            "pockets_cut_twice": sum(1 for n in cuts.values() if n > 1),
            "pockets_cut": len(cuts)}  # fmt: skip


def per_log(rows: Sequence[Mapping[str, Any]], n_logs: int) -> list[dict[str, Any]]:
    """One trial per log of the scene: its done job's row (else its last job's), and a
    failed row for each log that never got a job (not recognised)."""
    by_log: dict[str, Mapping[str, Any]] = {}
    for r in rows:
        if r["status"] == "done" or by_log.get(str(r["log"]), {}).get("status") != "done":
            by_log[str(r["log"])] = r
    out = [dict(r) for r in by_log.values()]
    for k in range(max(n_logs - len(out), 0)):
        out.append({"job": None, "log": f"unrecognised-{k}", "status": "no job",
                    "stable_grasp": False, "task_relevant": False, "joint_errors_mm": [],
                    "prep_s": 0.0, "total_s": None, "faults": []})  # fmt: skip
    return out


def hold_peaks(hold_events: Sequence[Sequence[Any]] | None) -> list[dict[str, Any]]:
    """Each hold the world ended (released or dropped): the TCP's peak acceleration over it
    and the grip's peak load (required / available force: 1 is the grip's limit in the
    world), from the sim host's hold events (measured in the world, not planned)."""
    return [
        {"kind": e[0], "instance": e[2], "peak_accel_m_s2": float(e[7]), "peak_load": float(e[8])}
        for e in hold_events or ()
        if e[0] in ("released", "dropped") and len(e) >= 9
    ]


def _hold_summary(scenes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    holds = [h for s in scenes for h in s.get("holds", [])]
    acc = [h["peak_accel_m_s2"] for h in holds]
    load = [h["peak_load"] for h in holds if math.isfinite(h["peak_load"])]
    return {
        "holds": len(holds),
        "holds_dropped": sum(h["kind"] == "dropped" for h in holds),
        "hold_tcp_accel_median_m_s2": statistics.median(acc) if acc else None,
        "hold_tcp_accel_max_m_s2": max(acc) if acc else None,
        "hold_load_median": statistics.median(load) if load else None,
        "hold_load_max": max(load) if load else None,
    }


def _pct(xs: Sequence[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def aggregate(cell: str, scenes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The benchmark's numbers from the scored scenes."""
    trials = [t for s in scenes for t in s.get("trials", [])]
    injected = Counter[str]()
    for s in scenes:
        injected.update(s.get("injected", {}))
    ledger = Counter[str]()
    for s in scenes:
        ledger.update(s.get("ledger", {}))
    out: dict[str, Any] = {
        "cell": cell,
        "scenes": len(scenes),
        "scene_errors": [s["error"] for s in scenes if s.get("error")],
        "restarts": sum(int(s.get("restarts", 0)) for s in scenes),
        "injected_faults": dict(injected),
        "injected_total": sum(injected.values()),
        "lost_jobs": ledger["lost"],
        "duplicated_jobs": ledger["duplicated"],
        "unbooked_deliveries": ledger["unbooked"],
        "open_jobs": ledger["open"],
        "done_on_other_objects": ledger["done_on_other"],
        "done_off_bin": ledger["done_off_bin"],
        "weighed_unnamed": ledger["weighed"],
        "pockets_cut_twice": ledger["pockets_cut_twice"],
        "wall_s": round(sum(float(s.get("wall_s", 0.0)) for s in scenes), 1),
    }
    if cell == "tools":
        ok = [t for t in trials if t["success"]]
        tct = [float(t["tct_s"]) for t in ok if t["tct_s"] is not None]
        per_class: dict[str, Any] = {}
        for name in sorted({t["class"] for t in trials}):
            ts = [t for t in trials if t["class"] == name]
            ct = [float(t["tct_s"]) for t in ts if t["success"] and t["tct_s"] is not None]
            per_class[name] = {
                "trials": len(ts),
                "success_rate": sum(t["success"] for t in ts) / len(ts),
                "tct_median_s": statistics.median(ct) if ct else None,
            }
        failures = Counter(t["failure"] for t in trials if not t["success"])
        recovered = [t for t in trials if sum(t["faults"].values()) > 0]
        out.update(
            trials=len(trials),
            success_rate=len(ok) / len(trials) if trials else None,
            tct_median_s=statistics.median(tct) if tct else None,
            tct_p90_s=_pct(tct, 90),
            tct_s=tct,
            per_class=per_class,
            failures={k: failures.get(k, 0) for k in FAILURE_CLASSES},
            trials_with_recovery=len(recovered),
            recoveries_saved=sum(t["success"] for t in recovered),
        )
        from bench.timing import pacing_summary, timing_summary

        out.update(timing_summary(trials))
        out.update(_hold_summary(scenes))
        out.update(pacing_summary(scenes))
    else:
        n = len(trials)
        errs = [e for t in trials for e in t["joint_errors_mm"]]
        prep = [t["prep_s"] for t in trials if t["total_s"]]
        total = [t["total_s"] for t in trials if t["total_s"]]
        out.update(
            logs=n,
            stable_grasp_rate=sum(t["stable_grasp"] for t in trials) / n if n else None,
            task_relevant_rate=sum(t["task_relevant"] for t in trials) / n if n else None,
            joint_error_mean_mm=statistics.fmean(errs) if errs else None,
            joint_error_max_mm=max(errs) if errs else None,
            prep_median_s=statistics.median(prep) if prep else None,
            prep_mean_s=statistics.fmean(prep) if prep else None,
            total_median_s=statistics.median(total) if total else None,
        )
    return out


def format_cell_bench(res: Mapping[str, Any], scenario: str) -> str:
    """Readable lines."""

    def f(v: Any, unit: str = "", pct: bool = False) -> str:
        if v is None:
            return "-"
        return f"{100 * v:.1f} %" if pct else f"{v:.2f}{unit}"

    lines = [f"bench cell {res['cell']}: {res['scenes']} scenes, wall {res['wall_s']:.0f} s"]
    if res["cell"] == "tools":
        paper = PAPER["tools"].get(scenario)
        lines += [
            f"  scenario {scenario}: {res['trials']} trials, success "
            f"{f(res['success_rate'], pct=True)} (paper 001: {f(paper, pct=True)})",
            f"  task completion time: median {f(res['tct_median_s'], ' s')}, "
            f"p90 {f(res['tct_p90_s'], ' s')} (paper 001 mean: "
            f"{f(PAPER['tools'].get(f'tct_{scenario}_s'), ' s')}; ours includes the 5 s hold)",
            f"  paper 001's task time (target chosen to release over the bin, no hold): median "
            f"{f(res.get('tct_paper_median_s'), ' s')}, "
            f"mean {f(res.get('tct_paper_mean_s'), ' s')}; whole cycle (Perceive to Perceive): "
            f"median {f(res.get('cycle_median_s'), ' s')}",
            "  mean time per state (successful trials): "
            + ", ".join(f"{k} {v:.2f} s" for k, v in list(res.get("state_mean_s", {}).items())[:8]),
        ]
        for name, c in res["per_class"].items():
            lines.append(
                f"    {name:12s} {c['trials']:4d} trials  success "
                f"{f(c['success_rate'], pct=True):>8s}  TCT median {f(c['tct_median_s'], ' s')}"
            )
        if res.get("holds"):
            lines.append(
                f"  loaded moves, measured in the world: {res['holds']} holds "
                f"({res['holds_dropped']} dropped); TCP peak acceleration median "
                f"{f(res['hold_tcp_accel_median_m_s2'], ' m/s²')}, max "
                f"{f(res['hold_tcp_accel_max_m_s2'], ' m/s²')}; grip load at its peak "
                f"(required / available force, 1 = the grip's limit) median "
                f"{f(res['hold_load_median'])}, max {f(res['hold_load_max'])}"
            )
        if res.get("moves_timed"):
            lines.append(
                f"  the simulated arm against the wall clock: {res['moves_timed']} moves took "
                f"median {f(res['move_time_ratio_median'])} x their planned time (p90 "
                f"{f(res['move_time_ratio_p90'])}), {res['servo_late_cycles']} servo refills "
                "late (the streaming process held up past two servo periods: a sim host "
                "short of CPU, fewer --workers)"
            )
        fails = ", ".join(f"{k} {v}" for k, v in res["failures"].items())
        lines.append(f"  failures: {fails}")
        lines.append(
            f"  trials with a recovery: {res['trials_with_recovery']}, "
            f"saved by it: {res['recoveries_saved']}"
        )
    else:
        lines += [
            f"  logs: {res['logs']}, stable grasp {f(res['stable_grasp_rate'], pct=True)} "
            f"(paper 000: 71 %), task-relevant {f(res['task_relevant_rate'], pct=True)} "
            f"(paper 000: 65 %)",
            f"  joint-fit error: mean {f(res['joint_error_mean_mm'], ' mm')}, "
            f"max {f(res['joint_error_max_mm'], ' mm')}",
            f"  preparation per log: median {f(res['prep_median_s'], ' s')} of "
            f"{f(res['total_median_s'], ' s')} in all",
            f"  joints cut more than once: {res.get('pockets_cut_twice', 0)}",
        ]
    inj = ", ".join(f"{k} {v}" for k, v in sorted(res["injected_faults"].items())) or "none"
    lines.append(
        f"  injected faults: {res['injected_total']} ({inj}); controller restarts "
        f"{res['restarts']}; lost jobs {res['lost_jobs']}, duplicated jobs "
        f"{res['duplicated_jobs']}, delivered but not booked {res['unbooked_deliveries']}, "
        f"left open (runs ended in Failed) {res['open_jobs']}, done jobs that carried "
        f"something else (a stone) {res.get('done_on_other_objects', 0)}, done jobs whose "
        f"tool lies in no bin {res.get('done_off_bin', 0)}, tools in a bin "
        f"booked only by a release's weight {res.get('weighed_unnamed', 0)}"
    )
    for e in res["scene_errors"]:
        lines.append(f"  scene error: {e}")
    return "\n".join(lines)
