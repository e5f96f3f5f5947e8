"""The memory shared between ``KukaRsiDriver`` and its responder process.

Lock-free ``RawArray`` cells: counters, state and joint vectors written only by the
responder under a sequence lock (``read_consistent`` copies a coherent snapshot), a few
cells written only by the owner (stop and halt request counters, close-with-Stop, output
values), and a ring of response latencies (ns). No lock is ever taken in the real-time cycle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.kuka_rsi.config import MAX_OUTPUTS

# Integer cells. SEQ..CLAMPED are written by the responder under the sequence lock.
SEQ, STATE, PACKETS, ANSWERED, FOREIGN, MALFORMED, OVERSIZE, EMPTY = range(8)
DUPLICATE, OUT_OF_ORDER, LATE, MAX_LATE_RUN, CLAMPED, ROBOT_DELAY, LAT_COUNT, STALE = range(8, 16)
# Owner-written cells. STOP_REQ and HALT_REQ only ever grow: a motion carries the values
# they had when it was sent, and a larger value in the cell is a request for it.
STOP_REQ, CLOSE_STOP, HALT_REQ, OUTPUT0 = 16, 17, 18, 19
N_INT = OUTPUT0 + MAX_OUTPUTS
COUNTER_NAMES = (
    "packets",
    "answered",
    "foreign",
    "malformed",
    "oversize",
    "empty",
    "duplicate",
    "out_of_order",
    "late",
    "max_late_run",
    "clamped",
    "robot_delay",
    "latency_samples",
    "stale_skipped",
)
# Float cells (rad): measured, commanded setpoint, start pose.
Q_MEAS, Q_CMD, Q0 = 0, 6, 12
N_FLOAT = 18
LATENCY_CAPACITY = 1 << 17  # 8.7 min at 4 ms


@dataclass
class SharedBlock:
    """The arrays shared with the owner; picklable into a spawned/forkserver child."""

    ints: Any  # multiprocessing RawArray('q', N_INT)
    floats: Any  # RawArray('d', N_FLOAT)
    latencies: Any  # RawArray('q', LATENCY_CAPACITY)

    def views(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
        """numpy views onto the shared memory (no copy)."""
        return (
            np.frombuffer(self.ints, dtype=np.int64),
            np.frombuffer(self.floats, dtype=np.float64),
            np.frombuffer(self.latencies, dtype=np.int64),
        )


def read_consistent(
    ints: NDArray[np.int64], floats: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Copy both arrays under the sequence lock (retry while the responder writes)."""
    for _ in range(1000):
        s0 = int(ints[SEQ])
        if s0 & 1:
            time.sleep(0)
            continue
        i_copy, f_copy = ints.copy(), floats.copy()
        if int(ints[SEQ]) == s0:
            return i_copy, f_copy
    return ints.copy(), floats.copy()
