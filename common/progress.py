"""One progress bar per long command (``bench cell``, ``dataset synth``, ``train``,
``plan logs``): on stderr, with the total, the rate and the ETA, shown on a terminal and
hidden when stderr is piped; lines printed while it runs go above it (``bar.write`` and the
console log handler use ``tqdm.write``), never through it.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

BAR_FORMAT = (
    "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} {unit} "
    "[{elapsed}<{remaining} ETA, {rate_fmt}{postfix}]"
)


def progress_bar(
    total: int,
    desc: str,
    unit: str,
    *,
    enabled: bool = True,
    file: TextIO | None = None,
    force: bool = False,
) -> Any:
    """A tqdm bar over ``total`` ``unit``s; ``enabled=False`` (``--no-progress``, ``--json``)
    or a stderr that is not a terminal hides it, ``force`` shows it anyway (tests)."""
    from tqdm import tqdm

    disable: bool | None = (not enabled) or (None if not force else False)
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=file if file is not None else sys.stderr,
        disable=disable,
        dynamic_ncols=True,
        bar_format=BAR_FORMAT,
        leave=True,
    )


def write_above(line: str, file: TextIO | None = None) -> None:
    """Print ``line`` above any bar (the bar redraws below it)."""
    from tqdm import tqdm

    tqdm.write(line, file=file if file is not None else sys.stderr)
