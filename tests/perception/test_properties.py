"""Property tests of the data-file reader: any text is a ``DatasetConfig`` or a
``DatasetError``, never another exception; names survive a round trip through YAML."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

import yaml
from hypothesis import given
from hypothesis import strategies as st

from common.errors import DatasetError
from perception.data import load_data_config

_DIR = Path(tempfile.mkdtemp(prefix="cc-datayaml-"))


@given(st.text(max_size=300))
def test_any_text_is_a_config_or_a_dataset_error(text: str) -> None:
    """Arbitrary text in data.yaml never raises anything but DatasetError."""
    path = _DIR / "data.yaml"
    path.write_text(text, encoding="utf-8")
    with contextlib.suppress(DatasetError):
        load_data_config(path)


_NAME = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), min_size=1)


@given(st.lists(_NAME, min_size=1, max_size=8), st.booleans())
def test_names_round_trip_as_list_or_mapping(names: list[str], as_mapping: bool) -> None:
    """Names written by PyYAML as a list or an index mapping read back in order."""
    body = dict(enumerate(names)) if as_mapping else names
    doc = {"path": ".", "train": "images/train", "val": "images/val", "names": body}
    path = _DIR / "names.yaml"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    assert load_data_config(path).names == tuple(names)
