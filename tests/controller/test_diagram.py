"""``cellctl diagram`` prints a Mermaid stateDiagram-v2 listing every state and substate."""

from __future__ import annotations

import re
import subprocess

import pytest
from conftest import CELLCTL, ENV, REPO

from states.table import all_paths, expand_source, state_tree, transition_table


def _parse(text: str) -> tuple[set[str], set[tuple[str, str, str]]]:
    """States declared (by id) and transitions (src, dst, label) of a Mermaid diagram."""
    lines = text.splitlines()
    assert lines[0] == "stateDiagram-v2"
    states: set[str] = set()
    edges: set[tuple[str, str, str]] = set()
    depth = 0
    for raw in lines[1:]:
        line = raw.strip()
        if m := re.fullmatch(r'state "([^"]+)" as (\w+)( \{)?', line):
            states.add(m.group(2))
            depth += 1 if m.group(3) else 0
        elif line == "}":
            depth -= 1
        elif m := re.fullmatch(r"(\[\*\]|\w+) --> (\[\*\]|\w+)(?:: (\w+))?", line):
            edges.add((m.group(1), m.group(2), m.group(3) or ""))
        elif line.startswith("note "):
            continue
        else:
            pytest.fail(f"unparsed diagram line: {raw!r}")
    assert depth == 0, "unbalanced composite states"
    return states, edges


@pytest.mark.parametrize(
    ("cell", "config"), [("tools", "config/tool_sorting.toml"), ("logs", "config/log_milling.toml")]
)
def test_diagram_lists_every_state_and_transition(cell: str, config: str) -> None:
    """Every state path is declared and every table transition appears as an edge."""
    proc = subprocess.run(
        [CELLCTL, "diagram", "--config", str(REPO / config)],
        capture_output=True,
        text=True,
        timeout=60,
        env=ENV,
        check=True,
    )
    states, edges = _parse(proc.stdout)
    assert states == set(all_paths(state_tree(cell)))  # type: ignore[arg-type]
    for t in transition_table(cell):  # type: ignore[arg-type]
        for src in expand_source(cell, t.source):  # type: ignore[arg-type]
            assert (src, t.dest, t.trigger) in edges
    assert ("[*]", "Init", "") in edges
    if cell == "logs":
        assert "Work_Mill_Cut" in states
    else:
        assert "Work_Mill" not in states
