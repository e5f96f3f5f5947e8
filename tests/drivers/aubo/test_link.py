"""Tests of the AUBO links: SDK error mapping, return codes, the SDK's login hash, and the
codec link against a raw server that misbehaves."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator

import pytest

from common.errors import DeviceUnavailable, DriverError, DriverProtocolError, DriverTimeout
from drivers.aubo import protocol as p
from drivers.aubo.link import CodecLink, check_return_code, map_sdk_exception, sdk_password_hash


def test_sdk_password_hash_is_captured_from_the_sdk() -> None:
    """The hash read back from the SDK's own login frame matches the recorded one."""
    assert sdk_password_hash("123456") == p.LOGIN_HASH_123456
    assert sdk_password_hash("another") != p.LOGIN_HASH_123456


@pytest.mark.parametrize(
    ("message", "error"),
    [
        ("RPC request timeout.", DriverTimeout),
        ("getRobotNames-RPC client has not connected", DeviceUnavailable),
        ("rob1.RobotState.getJointPositions--32601: Method not found", DriverProtocolError),
        (
            "rob1.RobotState.isPowerOn-[json.exception.type_error.302] type must be boolean",
            DriverProtocolError,
        ),
        ("No candidate robot names", DriverError),
    ],
)
def test_sdk_exception_messages_map_to_the_error_tree(message: str, error: type) -> None:
    """Each AuboException message observed in the probe maps to its documented class."""
    mapped = map_sdk_exception(message, "call", "aubo")
    assert type(mapped) is error
    assert message in str(mapped)


@pytest.mark.parametrize(
    ("code", "outcome"),
    [
        (0, False),
        (2, True),
        (3, True),
        (-1, DriverError),
        (1, DriverError),
        (4, DriverTimeout),
        (-5, DriverError),
        ("0", DriverProtocolError),
        (True, DriverProtocolError),
    ],
)
def test_return_codes(code: object, outcome: bool | type) -> None:
    """OK passes, queue full and busy ask for a retry, the rest raise their classes."""
    if isinstance(outcome, bool):
        assert check_return_code(code, "moveJoint", "aubo") is outcome
    else:
        with pytest.raises(outcome) as info:  # type: ignore[call-overload]
            check_return_code(code, "moveJoint", "aubo")
        assert type(info.value) is outcome


Handler = Callable[[socket.socket, p.FrameDecoder], None]


@pytest.fixture
def raw_server() -> Iterator[Callable[[Handler], int]]:
    """A one-connection loopback server running a given handler; yields a starter."""
    servers: list[socket.socket] = []
    threads: list[threading.Thread] = []

    def start(handler: Handler) -> int:
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        servers.append(srv)

        def run() -> None:
            conn, _ = srv.accept()
            with conn:
                handler(conn, p.FrameDecoder())

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        threads.append(thread)
        return int(srv.getsockname()[1])

    yield start
    for srv in servers:
        srv.close()
    for thread in threads:
        thread.join(timeout=2.0)


def _answer_version(conn: socket.socket, decoder: p.FrameDecoder) -> None:
    (payload,) = decoder.feed(conn.recv(4096))
    req = p.parse_message(payload)
    assert isinstance(req, p.RpcRequest)
    conn.sendall(p.encode_frame(p.build_result(req.id, p.INTERFACE_VERSION_CODE)))


def test_codec_link_skips_stale_answers(raw_server: Callable[[Handler], int]) -> None:
    """An answer with another id (late, from an earlier request) is skipped."""

    def handler(conn: socket.socket, decoder: p.FrameDecoder) -> None:
        _answer_version(conn, decoder)
        (payload,) = decoder.feed(conn.recv(4096))
        req = p.parse_message(payload)
        assert isinstance(req, p.RpcRequest)
        conn.sendall(p.encode_frame(p.build_result("stale-1", [9.0] * 6)))
        conn.sendall(p.encode_frame(p.build_result(req.id, [0.5] * 6)))
        conn.recv(10)

    link = CodecLink("aubo")
    link.connect("127.0.0.1", raw_server(handler), 1.0)
    assert link.call("RobotState", "getJointPositions", {}) == [0.5] * 6
    link.close()


def test_codec_link_garbage_answer_is_a_protocol_error(
    raw_server: Callable[[Handler], int],
) -> None:
    """A server answering bytes that are not a frame raises DriverProtocolError with them."""

    def handler(conn: socket.socket, decoder: p.FrameDecoder) -> None:
        _answer_version(conn, decoder)
        conn.recv(4096)
        conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")
        conn.recv(10)

    link = CodecLink("aubo")
    link.connect("127.0.0.1", raw_server(handler), 1.0)
    with pytest.raises(DriverProtocolError) as info:
        link.call("RobotState", "getJointPositions", {})
    assert info.value.data.startswith(b"HTTP/1.1")
    link.close()


def test_codec_link_closed_by_peer_is_unavailable(raw_server: Callable[[Handler], int]) -> None:
    """A server closing mid-request raises DeviceUnavailable."""

    def handler(conn: socket.socket, decoder: p.FrameDecoder) -> None:
        _answer_version(conn, decoder)
        conn.recv(4096)

    link = CodecLink("aubo")
    link.connect("127.0.0.1", raw_server(handler), 1.0)
    with pytest.raises(DeviceUnavailable):
        link.call("RobotState", "getJointPositions", {})
    with pytest.raises(DeviceUnavailable):
        link.call("RobotState", "getJointPositions", {})


def test_sdk_log_lines_are_logged_without_the_password_hash() -> None:
    """SDK log lines become aubo_sdk_logged events, with the echoed login frame redacted."""
    from structlog.testing import capture_logs

    from drivers.aubo.link import SdkLink
    from drivers.sim.aubo_emulator import AuboEmulatorProcess

    with AuboEmulatorProcess() as emu, capture_logs() as logs:
        link = SdkLink("aubo")
        link.connect("127.0.0.1", emu.port, 1.0)
        link.login("aubo", "123456")
        assert link.robot == "rob1"
        link.close()
    sdk_lines = [e for e in logs if e["event"] == "aubo_sdk_logged"]
    assert sdk_lines
    assert any("redacted" in e["message"] for e in sdk_lines)
    assert not any(p.LOGIN_HASH_123456 in str(e) for e in logs)
