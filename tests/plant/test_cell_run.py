"""A plant's asyncua client against ``cellctl run --sim``: it browses the PackTags,
subscribes, holds and unholds the cell, and reads the job counts after the run."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import cell_toml
from ctlproc import ctl, live_controller
from plantrig import free_port, run

from plant.client import make_client, provision, send_command, tag
from plant.packml import PackMLCommand, PackMLState

N_JOBS = 5


class Watch:
    """Every data change of the subscribed tags, in order."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, Any]] = []
        self.names: dict[Any, str] = {}

    def datachange_notification(self, node: Any, val: Any, _data: Any) -> None:
        self.seen.append((self.names[node.nodeid], val))

    async def until(self, name: str, value: Any, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while (name, value) not in self.seen:
            if time.monotonic() > deadline:
                raise AssertionError(f"{name} never became {value!r}; saw {self.seen[-8:]}")
            await asyncio.sleep(0.02)


async def _connect(url: str, server_cert: Path, who: Any, timeout_s: float = 40.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        client = await make_client(url, server_cert, who)
        try:
            await client.connect()
            return client
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


@pytest.mark.slow
def test_plant_client_against_a_simulated_run(sock_dir: Path) -> None:
    """Browse, subscribe, Hold → Held (the socket sees Paused), Unhold → Execute, then
    Complete and the counts, read before the server goes."""
    files = provision(sock_dir, free_port())
    extra = f"\n[opcua]\nenabled = true\nport = {files.settings.port}\nlinger_s = 8.0\n"
    (sock_dir / "cell.toml").write_text(cell_toml(n_objects=N_JOBS, motion_time_s=0.6, extra=extra))
    url = files.settings.endpoint_url()
    cert = files.settings.cert_file

    async def plant(proc: Any) -> dict[str, Any]:
        c = await _connect(url, cert, files.operator)
        try:
            from asyncua import ua

            idx = await c.get_namespace_index("urn:cellctl:packml")
            packml = await c.nodes.objects.get_child([f"{idx}:PackML"])
            browsed: dict[str, list[str]] = {}
            for group in await packml.get_children():
                gname = (await group.read_browse_name()).Name
                browsed[gname] = [
                    (await n.read_browse_name()).Name for n in await group.get_children()
                ]
            watch = Watch()
            nodes = [await tag(c, n) for n in ("Status.StateCurrent", "Cell.StatePath")]
            for n, name in zip(nodes, ("Status.StateCurrent", "Cell.StatePath"), strict=True):
                watch.names[n.nodeid] = name
            sub = await c.create_subscription(20, watch)
            await sub.subscribe_data_change(nodes, queuesize=20)  # every change, not the last
            await watch.until("Status.StateCurrent", PackMLState.EXECUTE.code)
            # Hold during a move (0.6 s): Holding lasts until it ends. Sent between two
            # quick steps, the cell was Paused within the server's 10 ms poll and Holding
            # was never published (a CI failure: codes [6] before Held); with 0.3 s moves
            # a loaded machine once saw "Approach" so late that the hold met its end.
            await watch.until("Cell.StatePath", "Approach")
            await send_command(c, PackMLCommand.HOLD)
            await watch.until("Status.StateCurrent", PackMLState.HELD.code)
            held_socket = ctl(sock_dir, "status")["state"]
            await send_command(c, PackMLCommand.UNHOLD)
            await watch.until("Cell.StatePath", "Work_Transfer_Carry", 5.0)
            await watch.until("Status.StateCurrent", PackMLState.COMPLETE.code, 60.0)
            counts = {
                n: await (await tag(c, n)).read_value()
                for n in ("Admin.ProdProcessedCount", "Admin.ProdDefectiveCount",
                          "Status.CurMachSpeed", "Cell.Kind", "Status.UnitModeCurrent")
            }  # fmt: skip
            codes = [v for n, v in watch.seen if n == "Status.StateCurrent"]
            return {"browsed": browsed, "held_socket": held_socket, "counts": counts,
                    "codes": codes, "ua": ua}  # fmt: skip
        finally:
            await c.disconnect()

    with live_controller(sock_dir) as proc:
        got = run(plant(proc), timeout_s=120.0)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert set(got["browsed"]) == {"Status", "Admin", "Command", "Cell"}
    assert {"StateCurrent", "UnitModeCurrent", "CurMachSpeed"} <= set(got["browsed"]["Status"])
    assert {"ProdProcessedCount", "ProdDefectiveCount", "StopReason"} <= set(
        got["browsed"]["Admin"]
    )
    assert got["browsed"]["Command"] == ["CntrlCmd"]
    assert {"Kind", "StatePath", "JobId", "JobLabel"} <= set(got["browsed"]["Cell"])
    assert got["held_socket"] == "Paused"
    held = got["codes"].index(PackMLState.HELD.code)
    assert PackMLState.HOLDING.code in got["codes"][:held]
    assert got["counts"]["Admin.ProdProcessedCount"] == N_JOBS
    assert got["counts"]["Admin.ProdDefectiveCount"] == 0
    assert got["counts"]["Status.CurMachSpeed"] > 0
    assert got["counts"]["Cell.Kind"] == "tools"
    assert got["counts"]["Status.UnitModeCurrent"] == 1
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["done"] == N_JOBS
    assert summary["visits"]["Paused"] == 1
