"""``cellctl report RUN_DIR``: the HTML report of a run, its plots and ``summary.json``.

``build_report`` loads and analyses the run (``report.analysis``), draws the plots and
writes the page (``report.plots``).
"""

from __future__ import annotations

import json
from pathlib import Path

from common.errors import ReportError
from report.analysis import ReportConfig, analyse, load_run, readme_results_table
from report.plots import draw_all, write_html


def build_report(
    run_dir: Path, out_dir: Path | None = None, config: ReportConfig | None = None
) -> Path:
    """Write ``index.html``, its PNGs and ``summary.json`` to ``out_dir``; returns index.html."""
    cfg = config or ReportConfig()
    data = load_run(run_dir, cfg)
    a = analyse(data, cfg)
    out = out_dir or run_dir / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(out, f"cannot create report folder ({exc})") from None
    plots, problems = draw_all(a, out, cfg)
    a.summary["plots"] = plots
    a.summary["notes"].extend(problems)
    a.summary["readme_table"] = readme_results_table(a.summary)
    try:
        (out / "summary.json").write_text(
            json.dumps(a.summary, indent=2, sort_keys=True, default=str), encoding="utf-8"
        )
        index = write_html(a, out, plots)
    except OSError as exc:
        raise ReportError(out, f"cannot write report ({exc})") from None
    return index
