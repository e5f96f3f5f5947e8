"""The RPC session with an ARCS controller, with SDK failures mapped onto ``common.errors``.

Two links speak the same wire format (``drivers.aubo.protocol``):

- ``SdkLink``: the vendor SDK ``pyaubo_sdk.RpcClient`` (the default, for the real arm).
- ``CodecLink``: our frame codec over a plain socket. The SDK holds the GIL for the
  whole of every call (measured: a Python thread got 1 iteration in during a 0.5 s
  ``connect``), so no other Python thread of the process runs while a request is in
  flight; an emulator in the same process cannot answer it at all. ``CodecLink`` is
  for that case (``--sim`` with an in-process emulator) and for diagnostics.

Both build the same named parameters in the SDK's positional order, so ``SdkLink``
passes them positionally to the SDK and ``CodecLink`` sends them as JSON.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

import structlog

from common.errors import DeviceUnavailable, DriverError, DriverProtocolError, DriverTimeout
from drivers.aubo import protocol as p

log = structlog.get_logger()

T = TypeVar("T")


class AuboLink(Protocol):
    """One logged-in RPC session; every call raises ``DriverError`` subclasses."""

    def connect(self, host: str, port: int, timeout_s: float) -> None:
        """Open the TCP link (the SDK also asks for the interface version)."""

    def login(self, user: str, password: str) -> None:
        """Log in and pick the robot (first of ``getRobotNames``)."""

    def close(self) -> None:
        """Close the link; safe to call twice."""

    def call(self, iface: str, method: str, params: dict[str, Any]) -> Any:
        """Call ``<robot>.<iface>.<method>`` with named params in the SDK's order."""


def _robot_prefix(robot: str, iface: str) -> str:
    return f"{robot}.{iface}." if iface else ""


class CodecLink:
    """ARCS RPC over a plain socket with ``drivers.aubo.protocol``; thread-safe."""

    def __init__(self, device: str) -> None:
        self._device = device
        self._sock: socket.socket | None = None
        self._decoder = p.FrameDecoder()
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._timeout_s = 1.0
        self.robot = ""

    def connect(self, host: str, port: int, timeout_s: float) -> None:
        """Open the socket and check the server's interface version answers."""
        self._timeout_s = timeout_s
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except ConnectionRefusedError as exc:
            raise DeviceUnavailable(f"{host}:{port} refused the connection", self._device) from exc
        except TimeoutError as exc:
            raise DriverTimeout(f"connect to {host}:{port}", self._device, timeout_s) from exc
        except OSError as exc:
            raise DeviceUnavailable(f"cannot reach {host}:{port}: {exc}", self._device) from exc
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._decoder = p.FrameDecoder()
        version = self.call("", "SystemInfo.getInterfaceVersionCode", {})
        log.debug("aubo_interface_version_read", device=self._device, version_code=version)

    def login(self, user: str, password: str) -> None:
        """Send the login text frame; a closed link afterwards means it was refused."""
        frame = p.build_login(user, sdk_password_hash(password))
        with self._lock:
            answer = self._exchange(frame, None)
        if answer != p.LOGIN_OK:
            raise DriverError(f"login as {user!r} refused: {answer!r}", self._device)
        names = self.call("", "getRobotNames", {})
        if not isinstance(names, list) or not names or not isinstance(names[0], str):
            raise DriverProtocolError(
                "getRobotNames gave no robot", self._device, repr(names).encode()
            )
        self.robot = names[0]

    def close(self) -> None:
        """Close the socket."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def call(self, iface: str, method: str, params: dict[str, Any]) -> Any:
        """One request/answer round trip; stale answers (other ids) are skipped."""
        rid = f"cellctl-{next(self._ids)}"
        name = _robot_prefix(self.robot, iface) + method
        payload = p.build_request(rid, name, params or None)
        with self._lock:
            raw = self._exchange(payload, rid)
        answer = p.parse_response(raw)
        if not answer.ok:
            raise DriverProtocolError(
                f"{name} answered error {answer.error_code}: {answer.error_message}",
                self._device,
                raw,
            )
        return answer.result

    def _exchange(self, payload: bytes, rid: str | None) -> bytes:
        sock = self._sock
        if sock is None:
            raise DeviceUnavailable("not connected", self._device)
        deadline = time.monotonic() + self._timeout_s
        try:
            sock.sendall(p.encode_frame(payload))
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    raise TimeoutError
                sock.settimeout(remaining)
                data = sock.recv(65536)
                if not data:
                    self.close()
                    raise DeviceUnavailable("controller closed the link", self._device)
                for frame in self._decoder.feed(data):
                    if rid is None or p.parse_response(frame).id == rid:
                        return frame
        except TimeoutError as exc:
            raise DriverTimeout(
                f"no answer to {payload[:60]!r}", self._device, self._timeout_s
            ) from exc
        except OSError as exc:
            self.close()
            raise DeviceUnavailable(f"link lost: {exc}", self._device) from exc


class SdkLink:
    """ARCS RPC through ``pyaubo_sdk.RpcClient``; the SDK serialises calls itself."""

    def __init__(self, device: str) -> None:
        self._device = device
        self._client: Any = None
        self._robot_iface: Any = None
        self.robot = ""

    def connect(self, host: str, port: int, timeout_s: float) -> None:
        """Create the client, set its request timeout, connect (codes -8, -7 mapped)."""
        import pyaubo_sdk

        self._client = pyaubo_sdk.RpcClient()
        self._client.setLogHandler(self._on_sdk_log)
        self._client.setRequestTimeout(max(1, round(timeout_s * 1000.0)))
        code = self._client.connect(host, port)
        if code == p.CONNECT_REFUSED:
            raise DeviceUnavailable(f"{host}:{port} refused the connection", self._device)
        if code == p.CONNECT_NO_ANSWER:
            raise DriverTimeout(f"{host}:{port} did not answer", self._device, timeout_s)
        if code != p.CONNECT_OK or not self._client.hasConnected():
            raise DeviceUnavailable(f"connect to {host}:{port} failed: code {code}", self._device)

    def login(self, user: str, password: str) -> None:
        """Log in and bind the first robot's interface."""
        try:
            self._sdk(lambda: self._client.login(user, password), "login")
        except DriverError as exc:
            if not self._client.hasConnected():
                raise DriverError(
                    f"login as {user!r} refused: the controller closed the link", self._device
                ) from exc
            raise
        names = self._sdk(self._client.getRobotNames, "getRobotNames")
        if not names:
            raise DriverProtocolError("getRobotNames gave no robot", self._device, b"[]")
        self.robot = str(names[0])
        self._robot_iface = self._client.getRobotInterface(self.robot)

    def close(self) -> None:
        """Disconnect the client."""
        client, self._client = self._client, None
        if client is not None:
            client.disconnect()

    def call(self, iface: str, method: str, params: dict[str, Any]) -> Any:
        """Call the SDK method of the same name with ``params`` as positionals."""
        if self._client is None or self._robot_iface is None:
            raise DeviceUnavailable("not connected", self._device)
        owner = getattr(self._robot_iface, f"get{iface}")()
        fn = getattr(owner, method)
        result = self._sdk(lambda: fn(*params.values()), f"{iface}.{method}")
        name = getattr(result, "name", None)
        return name if isinstance(name, str) else result

    def _sdk(self, fn: Callable[[], T], what: str) -> T:
        import pyaubo_sdk

        try:
            return fn()
        except pyaubo_sdk.AuboException as exc:
            raise map_sdk_exception(str(exc), what, self._device) from exc

    def _on_sdk_log(self, level: int, source: str, line: int, message: str) -> None:
        if p.LOGIN_TAG in message:  # the SDK echoes the login frame, password hash included
            message = message.split(p.LOGIN_TAG, maxsplit=1)[0] + "<login frame redacted>"
        log.debug(
            "aubo_sdk_logged",
            device=self._device,
            level=level,
            source=f"{source}:{line}",
            message=message.strip(),
        )


def map_sdk_exception(message: str, what: str, device: str) -> DriverError:
    """The ``common.errors`` class for an ``AuboException`` message (see protocol)."""
    text = f"{what}: {message}"
    if "timeout" in message.lower():
        return DriverTimeout(text, device, None)  # the SDK's own limit
    if "has not connected" in message or "has not logined" in message:
        return DeviceUnavailable(text, device)
    if "-32" in message or "json.exception" in message:
        return DriverProtocolError(text, device, message.encode())
    return DriverError(text, device)


@functools.lru_cache(maxsize=8)
def sdk_password_hash(password: str) -> str:
    """The hash the vendor SDK sends for ``password`` (its algorithm is not published).

    Captured offline: the SDK logs in to a loopback socket that never answers; the
    kernel queues its bytes, and the login frame is read back once the SDK gives up.
    Without the SDK only the default password's hash is known.
    """
    try:
        import pyaubo_sdk
    except ImportError as exc:
        if password == "123456":
            return p.LOGIN_HASH_123456
        raise DriverError("pyaubo-sdk is needed to hash a non-default password") from exc
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        client = pyaubo_sdk.RpcClient()
        client.setLogHandler(lambda *_: None)
        client.setRequestTimeout(20)
        client.connect("127.0.0.1", srv.getsockname()[1])
        with contextlib.suppress(pyaubo_sdk.AuboException):
            client.login("cellctl", password)
        conn, _ = srv.accept()
        with conn:
            conn.settimeout(1.0)
            decoder = p.FrameDecoder()
            try:
                while True:
                    data = conn.recv(65536)
                    if not data:
                        break
                    for frame in decoder.feed(data):
                        msg = p.parse_message(frame)
                        if isinstance(msg, p.LoginRequest):
                            client.disconnect()
                            return msg.password_hash
            finally:
                client.disconnect()
    raise DriverError("could not capture the SDK's login frame")


def joints_from(value: Any, device: str, dof: int = 6) -> list[float]:
    """A joint vector answer, checked."""
    if (
        not isinstance(value, Sequence)
        or len(value) != dof
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    ):
        raise DriverProtocolError("joint vector expected", device, repr(value).encode())
    return [float(x) for x in value]


def check_return_code(code: Any, what: str, device: str) -> bool:
    """Map a robot method's integer result; True means "retry later" (queue full, busy).

    Raises ``DriverError`` for "not running" (-1) and a bad safety state (1),
    ``DriverTimeout`` for the controller's own timeout (4), ``DriverProtocolError`` for a
    non-integer answer and ``DriverError`` for every other non-zero code.
    """
    if isinstance(code, bool) or not isinstance(code, int):
        raise DriverProtocolError(
            f"{what} returned {code!r}, not an int", device, repr(code).encode()
        )
    if code == p.ReturnCode.OK:
        return False
    if code in (p.ReturnCode.QUEUE_FULL, p.ReturnCode.BUSY):
        return True
    if code == p.ReturnCode.NOT_RUNNING:
        raise DriverError(f"{what} refused: robot is not running (code {code})", device)
    if code == p.ReturnCode.BAD_STATE:
        raise DriverError(f"{what} refused: safety state forbids motion (code {code})", device)
    if code == p.ReturnCode.TIMEOUT:
        raise DriverTimeout(f"{what}: controller timed out (code {code})", device, None)
    try:
        label = p.ReturnCode(code).name
    except ValueError:
        label = "unknown"
    raise DriverError(f"{what} failed with code {code} ({label})", device)
