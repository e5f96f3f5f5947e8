"""AUBO ARCS RPC wire format (TCP 30004): frame codec and JSON-RPC messages.

Shared by the ARCS emulator (``drivers.sim.aubo_emulator``) and by the driver's
diagnostics. Everything below was observed by running the vendor SDK ``pyaubo-sdk``
0.24.1 (``pyaubo_sdk.RpcClient``) against a loopback TCP listener and recording what it
sent and how it reacted to crafted answers (09:05-09:10 UTC, 2026-12-12).

Frame
    ``b"SOF"`` + one type byte ``0x01`` + payload length (4 bytes, big-endian, payload
    only) + payload. The same framing is used both ways. The SDK reads the length and
    takes that many bytes; a length of 0 is never taken as an answer (the call times
    out), and a length of 0xFFFFFFFF makes the SDK fail the call with ``std::bad_alloc``.

Session
    1. ``connect(host, port)`` sends ``{"id": ..., "jsonrpc": "2.0", "method":
       "SystemInfo.getInterfaceVersionCode"}`` and expects an int result; the SDK logs
       it as a version (24000 -> "0.24.0"). ``connect`` returns 0 on success, -8
       (``-AUBO_CONN_REFUSED``) when the port refuses, -7 when this first answer does
       not come within the request timeout.
    2. ``login(user, password)`` sends a *text* frame ``"__login__\\n<user>\\n<hash>\\n
       <sdk version>\\n"``; the hash is a deterministic digit string that depends only on
       the password (``LOGIN_HASH_123456`` for the AUBO default ``123456``). The SDK
       takes *any* non-empty answer frame as the end of login (it warns that the answer
       is not JSON-RPC, even for ``SUCCEED``); the emulator answers ``SUCCEED`` and, on a
       bad login, ``login failed`` and closes the connection.
    3. Right after login the SDK calls ``getRobotNames`` (list of str, e.g. ``["rob1"]``)
       and ``getAxisNames`` (list of str, may be empty).

Requests
    JSON-RPC 2.0 objects with a string id (``"6RL1mzdq-5Dxg-D92r"``); ``params`` is an
    object of named arguments and is left out when a method takes none. Robot methods
    are prefixed with the robot name: ``rob1.<Interface>.<method>``. Observed:

    ============================================  ===============================  ========
    method                                        params                           result
    ============================================  ===============================  ========
    rob1.RobotState.getJointPositions             -                                [6 rad]
    rob1.RobotState.getJointCurrents [3]          -                                [6 A]
    rob1.RobotState.getRobotModeType              -                                str [1]
    rob1.RobotState.getSafetyModeType             -                                str [1]
    rob1.RobotState.isPowerOn                     -                                bool
    rob1.MotionControl.moveJoint                  q, a, v, blend_radius, duration  int [2]
    rob1.MotionControl.getExecId                  -                                int
    rob1.MotionControl.getQueueSize               -                                int
    rob1.MotionControl.setServoMode               enable                           int
    rob1.MotionControl.isServoModeEnabled         -                                bool
    rob1.MotionControl.servoJoint                 q, a, v, t, lookahead_time, gain int
    rob1.MotionControl.stopJoint                  acc                              int
    rob1.MotionControl.stopMove                   quick, all_tasks                 int
    rob1.MotionControl.setSpeedFraction           fraction                         int
    rob1.IoControl.setStandardDigitalOutput       index, value                     int
    rob1.IoControl.getStandardDigitalOutput       index                            bool
    rob1.IoControl.getStandardDigitalOutputs      -                                int mask
    rob1.IoControl.getStandardDigitalOutputNum    -                                int
    rob1.IoControl.getStandardDigitalInput        index                            bool
    rob1.IoControl.setToolDigitalOutput           index, value                     int
    rob1.RobotManage.poweron / startup / poweroff -                                int
    rob1.RobotManage.setUnlockProtectiveStop      -                                int
    RuntimeMachine.getExecutionStatus             -                                object
    SystemInfo.getControlSoftwareFullVersion      -                                str
    ============================================  ===============================  ========

    [1] Enums travel as their names (``"Running"``, ``"Normal"``); an int or an unknown
    name is read by the SDK as the first enumerator (``NoController``, ``Undefined``).
    [2] Integer results are passed to Python unchanged, negative values included.
    [3] Added 2026-12-24: ``getRobotInterface(name).getRobotState().getJointCurrents()``
    of the same SDK sends this, and takes six numbers back (the driver's tests run it
    against the emulator); the unit (A) is the ARCS interface's, not measured on an arm.

Answers
    ``{"id": <same id>, "jsonrpc": "2.0", "result": ...}`` or ``{"id": ..., "jsonrpc":
    "2.0", "error": {"code": <negative int>, "message": str}}``. The SDK raises
    ``pyaubo_sdk.AuboException("<method>-<code>: <message>")`` for an error answer, an
    error code >= 0 (it reports ``-32603 invalid error response``), an answer without
    result/error, a non-JSON answer (``-32700``) and a result of the wrong JSON type
    (``[json.exception.type_error.302] ...``). An answer with another id, or none within
    ``setRequestTimeout(ms)``, raises ``AuboException("RPC request timeout.")``; after
    the server closed the link calls raise ``"RPC client has not connected"``. Calls
    from several threads on one client are serialised by the SDK (each waits its turn).
    The SDK does not release the GIL during a call: a Python thread got 1 iteration in
    while ``connect`` waited 0.5 s, so a server in the same Python process never
    answers it (``drivers.aubo.link.CodecLink`` exists for that case).

Return codes (``pyaubo_sdk.AuboErrorCodes``; the robot methods return them, and the
negative forms, as ints): 0 OK, 1 BAD_STATE (safety mode not Normal/Reduced/Recovery),
2 QUEUE_FULL (planning queue full), 3 BUSY (previous command still running), 4 TIMEOUT,
-1 (``-AUBO_BAD_STATE``: robot mode not Running), -5 (``-AUBO_INVL_ARGUMENT``: wrong
array length or argument). ``ReturnCode`` lists them; the driver maps them to outcomes.
"""

from __future__ import annotations

import enum
import json
import struct
from dataclasses import dataclass
from typing import Any

from common.errors import DriverProtocolError

FRAME_MAGIC = b"SOF"
FRAME_TYPE_RPC = 0x01
HEADER_BYTES = 8
DEFAULT_MAX_PAYLOAD_BYTES = 1 << 20
LOGIN_TAG = "__login__"
LOGIN_OK = b"SUCCEED"
LOGIN_FAILED = b"login failed"
# What pyaubo-sdk 0.24.1 sends as the hash of the AUBO default password "123456".
LOGIN_HASH_123456 = "3353545435353664345433434443435463466335333566235443434253142434333426365553"
INTERFACE_VERSION_CODE = 24000  # read by the SDK as "0.24.0", the version it speaks
# What ``RpcClient.connect`` returns.
CONNECT_OK = 0
CONNECT_REFUSED = -8  # -AUBO_CONN_REFUSED
CONNECT_NO_ANSWER = -7  # the interface-version request timed out

# JSON-RPC 2.0 error codes (negative, as the SDK requires).
RPC_PARSE_ERROR = -32700
RPC_INVALID_REQUEST = -32600
RPC_METHOD_NOT_FOUND = -32601
RPC_INVALID_PARAMS = -32602
RPC_INTERNAL_ERROR = -32603
RPC_NOT_LOGGED_IN = -32000

_HEADER = struct.Struct(">3sBI")


class ReturnCode(enum.IntEnum):
    """Integer results of ARCS robot methods (``AuboErrorCodes`` and negatives)."""

    OK = 0
    BAD_STATE = 1
    QUEUE_FULL = 2
    BUSY = 3
    TIMEOUT = 4
    INVALID_ARGUMENT = 5
    NOT_RUNNING = -1  # -AUBO_BAD_STATE
    NEG_INVALID_ARGUMENT = -5  # -AUBO_INVL_ARGUMENT


class RobotMode(enum.Enum):
    """``RobotModeType`` names as they travel on the wire."""

    NO_CONTROLLER = "NoController"
    DISCONNECTED = "Disconnected"
    CONFIRM_SAFETY = "ConfirmSafety"
    BOOTING = "Booting"
    POWER_OFF = "PowerOff"
    POWER_ON = "PowerOn"
    IDLE = "Idle"
    BRAKE_RELEASING = "BrakeReleasing"
    BACK_DRIVE = "BackDrive"
    RUNNING = "Running"
    MAINTAINCE = "Maintaince"
    ERROR = "Error"
    POWER_OFFING = "PowerOffing"


class SafetyMode(enum.Enum):
    """``SafetyModeType`` names as they travel on the wire."""

    UNDEFINED = "Undefined"
    NORMAL = "Normal"
    REDUCED_MODE = "ReducedMode"
    RECOVERY = "Recovery"
    VIOLATION = "Violation"
    PROTECTIVE_STOP = "ProtectiveStop"
    SAFEGUARD_STOP = "SafeguardStop"
    SYSTEM_EMERGENCY_STOP = "SystemEmergencyStop"
    ROBOT_EMERGENCY_STOP = "RobotEmergencyStop"
    FAULT = "Fault"


# Safety modes in which the arm may move.
MOTION_SAFETY_MODES = frozenset({SafetyMode.NORMAL, SafetyMode.REDUCED_MODE, SafetyMode.RECOVERY})


@dataclass(frozen=True)
class LoginRequest:
    """The SDK's text login frame."""

    user: str
    password_hash: str
    sdk_version: str


@dataclass(frozen=True)
class RpcRequest:
    """A JSON-RPC 2.0 request; ``params`` holds named arguments (empty when absent)."""

    id: str | int | None
    method: str
    params: dict[str, Any]


@dataclass(frozen=True)
class RpcResponse:
    """A JSON-RPC 2.0 answer: a result, or an error code and message."""

    id: str | int | None
    result: Any = None
    error_code: int | None = None
    error_message: str = ""

    @property
    def ok(self) -> bool:
        """True for a result answer."""
        return self.error_code is None


def encode_frame(payload: bytes) -> bytes:
    """Wrap ``payload`` in the ``SOF`` header."""
    if not payload:
        raise DriverProtocolError("empty payload cannot be framed", "aubo", payload)
    return _HEADER.pack(FRAME_MAGIC, FRAME_TYPE_RPC, len(payload)) + payload


class FrameDecoder:
    """Incremental frame reader: feed bytes as they arrive, get whole payloads back.

    A bad magic, an unknown type byte, a zero length or a length above
    ``max_payload_bytes`` raises ``DriverProtocolError`` carrying the buffered bytes;
    the stream cannot be resynchronised after that, so the caller drops the link.
    """

    def __init__(self, max_payload_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> None:
        self._max = max_payload_bytes
        self._buf = bytearray()

    @property
    def pending_bytes(self) -> int:
        """Bytes received but not yet part of a whole frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes]:
        """Append ``data``; return the payloads of all frames now complete."""
        self._buf += data
        out: list[bytes] = []
        while True:
            if len(self._buf) < HEADER_BYTES:
                # Reject a wrong magic as soon as its bytes are in.
                head = bytes(self._buf[: len(FRAME_MAGIC)])
                if not FRAME_MAGIC.startswith(head):
                    raise DriverProtocolError("bad frame magic", "aubo", bytes(self._buf))
                return out
            magic, kind, length = _HEADER.unpack_from(self._buf)
            if magic != FRAME_MAGIC:
                raise DriverProtocolError("bad frame magic", "aubo", bytes(self._buf))
            if kind != FRAME_TYPE_RPC:
                raise DriverProtocolError(
                    f"unknown frame type 0x{kind:02x}", "aubo", bytes(self._buf)
                )
            if length == 0 or length > self._max:
                raise DriverProtocolError(
                    f"frame length {length} outside 1..{self._max}", "aubo", bytes(self._buf)
                )
            if len(self._buf) < HEADER_BYTES + length:
                return out
            out.append(bytes(self._buf[HEADER_BYTES : HEADER_BYTES + length]))
            del self._buf[: HEADER_BYTES + length]


def decode_frames(data: bytes, max_payload_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES) -> list[bytes]:
    """Payloads of ``data``, which must hold whole frames only."""
    decoder = FrameDecoder(max_payload_bytes)
    payloads = decoder.feed(data)
    if decoder.pending_bytes:
        raise DriverProtocolError("truncated frame", "aubo", data)
    return payloads


def build_login(user: str, password_hash: str, sdk_version: str = "0.24.0") -> bytes:
    """Login payload as the SDK sends it."""
    for part in (user, password_hash, sdk_version):
        if not part or "\n" in part:
            raise DriverProtocolError("login field empty or holds a newline", "aubo", b"")
    return f"{LOGIN_TAG}\n{user}\n{password_hash}\n{sdk_version}\n".encode()


def build_request(request_id: str | int, method: str, params: dict[str, Any] | None) -> bytes:
    """JSON-RPC request payload; ``params`` left out when None, as the SDK does."""
    msg: dict[str, Any] = {"id": request_id, "jsonrpc": "2.0", "method": method}
    if params is not None:
        msg["params"] = params
    return json.dumps(msg, separators=(",", ":")).encode()


def build_result(request_id: str | int | None, result: Any) -> bytes:
    """JSON-RPC result payload."""
    return json.dumps(
        {"id": request_id, "jsonrpc": "2.0", "result": result}, separators=(",", ":")
    ).encode()


def build_error(request_id: str | int | None, code: int, message: str) -> bytes:
    """JSON-RPC error payload; ``code`` must be negative for the SDK to accept it."""
    return json.dumps(
        {"id": request_id, "jsonrpc": "2.0", "error": {"code": code, "message": message}},
        separators=(",", ":"),
    ).encode()


def _json_object(payload: bytes) -> dict[str, Any]:
    try:
        msg = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise DriverProtocolError(f"payload is not JSON: {exc}", "aubo", payload) from exc
    except RecursionError:  # a payload of a few kB nested deeper than the parser's stack
        raise DriverProtocolError("payload nested too deep", "aubo", payload) from None
    if not isinstance(msg, dict):
        raise DriverProtocolError("JSON-RPC message is not an object", "aubo", payload)
    if msg.get("jsonrpc") != "2.0":
        raise DriverProtocolError("jsonrpc member is not '2.0'", "aubo", payload)
    rid = msg.get("id")
    if rid is not None and (isinstance(rid, bool) or not isinstance(rid, str | int)):
        raise DriverProtocolError("id is not a string or integer", "aubo", payload)
    return msg


def parse_message(payload: bytes) -> LoginRequest | RpcRequest:
    """A client payload: the login text frame or a JSON-RPC request."""
    if payload.startswith(LOGIN_TAG.encode()):
        try:
            text = payload.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DriverProtocolError("login frame is not UTF-8", "aubo", payload) from exc
        parts = text.split("\n")
        if len(parts) != 5 or parts[0] != LOGIN_TAG or parts[4] != "" or not all(parts[1:4]):
            raise DriverProtocolError("login frame is not 4 lines", "aubo", payload)
        return LoginRequest(user=parts[1], password_hash=parts[2], sdk_version=parts[3])
    msg = _json_object(payload)
    method = msg.get("method")
    if not isinstance(method, str) or not method:
        raise DriverProtocolError("request without a method name", "aubo", payload)
    params = msg.get("params", {})
    if not isinstance(params, dict):
        raise DriverProtocolError("params is not an object", "aubo", payload)
    return RpcRequest(id=msg.get("id"), method=method, params=params)


def parse_response(payload: bytes) -> RpcResponse:
    """A server payload: a JSON-RPC result or error answer."""
    msg = _json_object(payload)
    rid = msg.get("id")
    if "error" in msg:
        err = msg["error"]
        if (
            not isinstance(err, dict)
            or not isinstance(err.get("code"), int)
            or isinstance(err.get("code"), bool)
            or err["code"] >= 0
            or not isinstance(err.get("message"), str)
        ):
            raise DriverProtocolError("error needs a negative code and a message", "aubo", payload)
        return RpcResponse(id=rid, error_code=err["code"], error_message=err["message"])
    if "result" not in msg:
        raise DriverProtocolError("answer holds neither result nor error", "aubo", payload)
    return RpcResponse(id=rid, result=msg["result"])
