"""KUKA RSI (Ethernet RSI) wire format: ``<Rob>`` from the robot, ``<Sen>`` from the PC.

Both directions live here so the driver and the robot emulator share one codec:

- ``parse_rob`` / ``RobEncoder``: the robot's datagram (driver reads, emulator writes).
- ``SenEncoder`` / ``parse_sen``: the sensor's answer (driver writes, emulator reads).

Parsing uses a real XML parser (``xml.etree.ElementTree``) only on documents that pass
the byte guards before it (``RefusedMarkup`` otherwise): a size limit; plain ASCII text
(a UTF-16 document, a byte-order mark or a NUL never reaches the parser, so no encoding
declaration can hide markup from the byte checks); the first element is the expected
root (``<Rob`` or ``<Sen``), so there is no XML declaration; no ``<!`` and no ``<?``
anywhere (no DTD, no entity declarations, no comments, no CDATA, no processing
instructions: nothing RSI sends needs them, and entity expansion is the classic XML
bomb); at most ``MAX_ELEMENTS`` elements, which bounds the parse. On the parsed tree,
nesting deeper than ``MAX_DEPTH`` is refused too, and every number must be finite and
the IPOC a short token of safe characters (so it can be echoed verbatim unescaped).
Malformed input raises ``DriverProtocolError`` carrying the bytes. Angles on the wire
are degrees, lengths millimetres; this module converts nothing, the responder converts
once at its boundary.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from common.errors import DriverProtocolError, RefusedMarkup

AXES = ("A1", "A2", "A3", "A4", "A5", "A6")
CART = ("X", "Y", "Z", "A", "B", "C")
DEFAULT_MAX_DATAGRAM_BYTES = 4096
MAX_DEPTH = 2  # <Rob> / <AIPos>, <Sen> / <AK>: RSI has no element inside an element's child
MAX_ELEMENTS = 64
_PLAIN_ASCII = bytes(range(0x20, 0x7F)) + b"\t\r\n"
_IPOC_RE = re.compile(r"[0-9A-Za-z_.:+\-]{1,32}")
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,31}")
_MICRO = 1_000_000
RESERVED_SEN_ELEMENTS = frozenset({"AK", "RKorr", "Stop", "IPOC"})

Vec6 = tuple[float, float, float, float, float, float]


def is_xml_name(name: str) -> bool:
    """True when ``name`` is a plain element/attribute name this codec will write."""
    return _NAME_RE.fullmatch(name) is not None


def is_ipoc(token: str) -> bool:
    """True when ``token`` is an IPOC this codec accepts and echoes verbatim."""
    return _IPOC_RE.fullmatch(token) is not None


@dataclass(frozen=True)
class RobFrame:
    """One parsed ``<Rob>`` datagram; angles in degrees, lengths in mm (wire units)."""

    robot_type: str
    ipoc: str
    aipos_deg: Vec6
    rist_mm_deg: Vec6 | None = None
    aspos_deg: Vec6 | None = None
    delay_count: int | None = None


@dataclass(frozen=True)
class SenFrame:
    """One parsed ``<Sen>`` datagram: AK corrections (deg), Stop flag, outputs, IPOC."""

    sen_type: str
    ipoc: str
    ak_deg: Vec6
    stop: bool | None
    outputs: Mapping[str, int]


def _fail(message: str, data: bytes) -> DriverProtocolError:
    return DriverProtocolError(message, device="rsi", data=bytes(data[:256]))


def _refuse(message: str, data: bytes) -> RefusedMarkup:
    return RefusedMarkup(message, device="rsi", data=bytes(data[:256]))


def _xml_root(data: bytes, root_tag: str, max_bytes: int) -> ET.Element | None:
    """Parse ``data`` to its root element; None for an empty datagram or empty root."""
    if len(data) > max_bytes:
        raise _fail(f"datagram of {len(data)} bytes exceeds {max_bytes}", data)
    if not data.strip(b" \t\r\n\x00"):
        return None
    if data.translate(None, _PLAIN_ASCII):
        raise _refuse("not plain ASCII text (UTF-16, a byte-order mark, NUL or 8-bit)", data)
    start = data.lstrip(b" \t\r\n")
    opened = start[1 : 1 + len(root_tag) + 1]
    if not start.startswith(b"<") or opened.rstrip(b" \t\r\n/>") != root_tag.encode():
        raise _refuse(f"does not start with <{root_tag}>", data)
    if b"<!" in data or b"<?" in data:
        raise _refuse("DTD, entity, comment, CDATA or processing instruction refused", data)
    if data.count(b"<") > 2 * MAX_ELEMENTS:
        raise _refuse(f"more than {MAX_ELEMENTS} elements", data)
    try:
        root = ET.fromstring(data)
    except (ET.ParseError, ValueError, UnicodeError, OverflowError) as exc:
        raise _fail(f"not well-formed XML: {exc}", data) from exc
    if root.tag != root_tag:  # pragma: no cover - the first-element guard refuses it
        raise _fail(f"root element {root.tag!r} is not <{root_tag}>", data)
    if any(len(child) for child in root):
        raise _refuse(f"nested deeper than {MAX_DEPTH} levels", data)
    if len(root) == 0 and not (root.text or "").strip():
        return None
    return root


def _type_attr(root: ET.Element) -> str:
    value = root.get("Type")
    if value is None:
        value = root.get("TYPE", "")
    return value


def _number(text: str | None, what: str, data: bytes) -> float:
    if text is None:
        raise _fail(f"{what} missing", data)
    try:
        value = float(text)
    except ValueError as exc:
        raise _fail(f"{what}={text[:32]!r} is not a number", data) from exc
    if not math.isfinite(value):
        raise _fail(f"{what}={text[:32]!r} is not finite", data)
    return value


def _vec6(
    root: ET.Element, tag: str, keys: Sequence[str], data: bytes, required: bool
) -> Vec6 | None:
    elem = root.find(tag)
    if elem is None:
        if required:
            raise _fail(f"<{tag}> missing", data)
        return None
    attrib = elem.attrib
    try:  # fast path: six plain finite numbers
        v = [float(attrib[k]) for k in keys]
        ok = all(map(math.isfinite, v))
    except (KeyError, ValueError):
        ok = False
    if not ok:  # slow path names the offending attribute
        v = [_number(attrib.get(k), f"{tag}.{k}", data) for k in keys]
    return (v[0], v[1], v[2], v[3], v[4], v[5])


def _ipoc(root: ET.Element, data: bytes) -> str:
    elem = root.find("IPOC")
    if elem is None:
        raise _fail("<IPOC> missing", data)
    token = (elem.text or "").strip()
    if not is_ipoc(token):
        raise _fail(f"IPOC {token[:40]!r} is not a short token", data)
    return token


def parse_rob(data: bytes, max_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES) -> RobFrame | None:
    """Parse a robot datagram; None for the empty first frame some RSI versions send.

    ``AIPos`` and ``IPOC`` are required; ``RIst``, ``ASPos`` and ``Delay`` are optional.
    Raises ``DriverProtocolError`` (with the bytes) on anything malformed.
    """
    root = _xml_root(data, "Rob", max_bytes)
    if root is None:
        return None
    aipos = _vec6(root, "AIPos", AXES, data, required=True)
    if aipos is None:  # pragma: no cover - required=True raises instead
        raise _fail("<AIPos> missing", data)
    delay: int | None = None
    delay_elem = root.find("Delay")
    if delay_elem is not None:
        d = _number(delay_elem.get("D"), "Delay.D", data)
        if d < 0 or d != int(d) or d > 2**62:
            raise _fail(f"Delay.D={d!r} is not a count", data)
        delay = int(d)
    return RobFrame(
        robot_type=_type_attr(root),
        ipoc=_ipoc(root, data),
        aipos_deg=aipos,
        rist_mm_deg=_vec6(root, "RIst", CART, data, required=False),
        aspos_deg=_vec6(root, "ASPos", AXES, data, required=False),
        delay_count=delay,
    )


def parse_sen(
    data: bytes,
    output_names: Sequence[str] = (),
    max_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES,
) -> SenFrame:
    """Parse a sensor answer (the emulator's side); ``AK`` and ``IPOC`` are required.

    ``output_names`` lists the digital-output elements to read (0/1 each, optional).
    """
    root = _xml_root(data, "Sen", max_bytes)
    if root is None:
        raise _fail("empty <Sen>", data)
    ak = _vec6(root, "AK", AXES, data, required=True)
    if ak is None:  # pragma: no cover - required=True raises instead
        raise _fail("<AK> missing", data)
    stop: bool | None = None
    stop_elem = root.find("Stop")
    if stop_elem is not None:
        text = (stop_elem.text or "").strip()
        if text not in ("0", "1"):
            raise _fail(f"Stop={text[:8]!r} is not 0 or 1", data)
        stop = text == "1"
    outputs: dict[str, int] = {}
    for name in output_names:
        elem = root.find(name)
        if elem is None:
            continue
        text = (elem.text or "").strip()
        if text not in ("0", "1"):
            raise _fail(f"{name}={text[:8]!r} is not 0 or 1", data)
        outputs[name] = int(text)
    return SenFrame(
        sen_type=_type_attr(root), ipoc=_ipoc(root, data), ak_deg=ak, stop=stop, outputs=outputs
    )


def _micro_bounds(lo_deg: Sequence[float], hi_deg: Sequence[float]) -> tuple[list[int], list[int]]:
    """AXISCORR limits as integer micro-degrees, rounded inward so a written value fits."""
    lo = [math.ceil(v * _MICRO - 1e-6) for v in lo_deg]
    hi = [math.floor(v * _MICRO + 1e-6) for v in hi_deg]
    return lo, hi


class SenEncoder:
    """Writes ``<Sen>`` answers; every AK is clamped to AXISCORR in the encoder itself.

    The clamp works on the six-decimal value actually written, so no number on the wire
    can lie outside ``[axiscorr_min_deg, axiscorr_max_deg]``, not even by rounding.
    """

    def __init__(
        self,
        sen_type: str,
        axiscorr_min_deg: Sequence[float],
        axiscorr_max_deg: Sequence[float],
        output_names: Sequence[str] = (),
        send_stop: bool = True,
    ) -> None:
        if not is_xml_name(sen_type):
            raise ValueError(f"sentype {sen_type!r} is not a plain XML name")
        for name in output_names:
            if not is_xml_name(name) or name in RESERVED_SEN_ELEMENTS:
                raise ValueError(f"output element {name!r} is not a free plain XML name")
        self._head = f'<Sen Type="{sen_type}"><AK '.encode()
        self._lo, self._hi = _micro_bounds(axiscorr_min_deg, axiscorr_max_deg)
        self._names = tuple(output_names)
        self._send_stop = send_stop
        self.clamped_count = 0

    def encode(
        self, ipoc: str, ak_deg: Sequence[float], stop: bool, outputs: Sequence[int] = ()
    ) -> bytes:
        """One answer; ``outputs`` holds 0/1 per configured output name (missing: 0)."""
        if not is_ipoc(ipoc):
            raise ValueError(f"IPOC {ipoc[:40]!r} is not a short token")
        parts: list[str] = []
        clamped = False
        for i in range(6):
            v = ak_deg[i]
            if not math.isfinite(v):
                raise ValueError(f"AK A{i + 1} is not finite")
            q = round(v * _MICRO)
            if q > self._hi[i]:
                q, clamped = self._hi[i], True
            elif q < self._lo[i]:
                q, clamped = self._lo[i], True
            parts.append(f'A{i + 1}="{q / _MICRO:.6f}"')
        if clamped:
            self.clamped_count += 1
        body = " ".join(parts) + "/>"
        if self._send_stop:
            body += f"<Stop>{1 if stop else 0}</Stop>"
        for j, name in enumerate(self._names):
            value = 1 if j < len(outputs) and outputs[j] else 0
            body += f"<{name}>{value}</{name}>"
        body += f"<IPOC>{ipoc}</IPOC></Sen>"
        return self._head + body.encode()


class RobEncoder:
    """Writes ``<Rob Type="KUKA">`` datagrams (the robot emulator's side)."""

    def __init__(self, robot_type: str = "KUKA") -> None:
        if not is_xml_name(robot_type):
            raise ValueError(f"robot type {robot_type!r} is not a plain XML name")
        self._head = f'<Rob Type="{robot_type}">'

    def encode(
        self,
        ipoc: str,
        aipos_deg: Sequence[float],
        aspos_deg: Sequence[float] | None = None,
        rist_mm_deg: Sequence[float] | None = None,
        delay_count: int = 0,
    ) -> bytes:
        """One robot datagram in the element order the KUKA controller uses."""
        if not is_ipoc(ipoc):
            raise ValueError(f"IPOC {ipoc[:40]!r} is not a short token")
        out = [self._head]
        if rist_mm_deg is not None:
            out.append(_attrs("RIst", CART, rist_mm_deg))
        out.append(_attrs("AIPos", AXES, aipos_deg))
        if aspos_deg is not None:
            out.append(_attrs("ASPos", AXES, aspos_deg))
        out.append(f'<Delay D="{int(delay_count)}"/><IPOC>{ipoc}</IPOC></Rob>')
        return "".join(out).encode()


def _attrs(tag: str, keys: Sequence[str], values: Sequence[float]) -> str:
    if len(values) != len(keys):
        raise ValueError(f"{tag} needs {len(keys)} values, got {len(values)}")
    inner = " ".join(f'{k}="{float(v):.6f}"' for k, v in zip(keys, values, strict=True))
    return f"<{tag} {inner}/>"
