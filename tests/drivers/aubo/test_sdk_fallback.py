"""Packaging of the AUBO SDK: an extra, not a requirement; without it the driver speaks our
own codec and says so in the log."""

from __future__ import annotations

import re
import tomllib

import pytest
from conftest import REPO
from structlog.testing import capture_logs

from drivers.aubo import driver
from drivers.aubo.config import AuboConfig
from drivers.aubo.link import CodecLink, SdkLink


def _cfg(link: str) -> AuboConfig:
    return AuboConfig(name="aubo", host="127.0.0.1", link=link)  # type: ignore[arg-type]


def test_sdk_absent_falls_back_to_the_codec_and_logs_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """``link = "sdk"`` without pyaubo_sdk installed gives a CodecLink and one warning."""
    monkeypatch.setattr(driver, "sdk_available", lambda: False)
    with capture_logs() as logs:
        link = driver.make_link(_cfg("sdk"))
    assert isinstance(link, CodecLink)
    assert [e["event"] for e in logs] == ["aubo_sdk_missing_using_codec"]
    assert "cellctl[aubo]" in logs[0]["hint"]


def test_sdk_present_is_used_and_codec_is_asked_for_by_name(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the SDK the default link is the SDK's; ``link = "codec"`` never looks for it."""
    monkeypatch.setattr(driver, "sdk_available", lambda: True)
    assert isinstance(driver.make_link(_cfg("sdk")), SdkLink)
    monkeypatch.setattr(driver, "sdk_available", lambda: pytest.fail("looked for the SDK"))
    assert isinstance(driver.make_link(_cfg("codec")), CodecLink)


def test_pyproject_extras_and_python_range() -> None:
    """Python 3.11 and up; the AUBO SDK (3.11 only) and RealSense are extras; the test-only
    Modbus master is in dev; the Makefile installs torch's CPU build by name."""
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert meta["requires-python"] == ">=3.11"
    deps = " ".join(meta["dependencies"])
    for name in ("pyaubo-sdk", "minimalmodbus", "pyrealsense2"):
        assert name not in deps
    extras = meta["optional-dependencies"]
    assert extras["aubo"] == ["pyaubo-sdk==0.24.1; python_version < '3.12'"]
    assert any(d.startswith("pyrealsense2") for d in extras["realsense"])
    assert any(d.startswith("minimalmodbus") for d in extras["dev"])
    assert any(d.startswith("pyyaml") for d in meta["dependencies"])
    make = (REPO / "Makefile").read_text()
    assert re.search(r"^TORCH_CPU \?= torch==2\.13\.0\+cpu$", make, re.M)
    assert '"$(TORCH_CPU)"' in make
