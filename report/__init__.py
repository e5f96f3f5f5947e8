"""``cellctl report``: what a run left behind, as an HTML page and the README's table.

- ``analysis``: load a run (job store, logs, bench JSON, eval outputs), analyse it, and
  write the README results table (``readme_results_table``).
- ``plots``: the PNGs and the HTML page of an analysis.
- ``build``: ``build_report``, the three above in order.

Only the command line imports this package (import-linter).
"""
