"""The RSI codec: both directions, its guards, its clamp, and a fuzz run of 2 x 10,000."""

from __future__ import annotations

import random

import pytest

from common.errors import DriverProtocolError, RefusedMarkup
from drivers.kuka_rsi.protocol import (
    RobEncoder,
    SenEncoder,
    parse_rob,
    parse_sen,
)

ROB = (
    b'<Rob TYPE="KUKA"><RIst X="1502.1" Y="-20.5" Z="1800.0" A="180.0" B="0.0" C="90.0"/>'
    b'<RSol X="1502.1" Y="-20.5" Z="1800.0" A="180.0" B="0.0" C="90.0"/>'
    b'<AIPos A1="10.5" A2="-90.0" A3="90.25" A4="0.0" A5="45.0" A6="-1.5"/>'
    b'<ASPos A1="10.4" A2="-90.0" A3="90.25" A4="0.0" A5="45.0" A6="-1.5"/>'
    b'<Delay D="3"/><Digout o1="0" o2="1"/><IPOC>4208236</IPOC></Rob>'
)
LO = (-10.0, -5.0, -5.0, -20.0, -20.0, -0.1234567)
HI = (10.0, 5.0, 5.0, 20.0, 20.0, 0.1234567)


def test_parse_rob_reads_fields_and_type_spellings() -> None:
    """A KUKA datagram yields AIPos, ASPos, RIst, Delay and the IPOC text verbatim."""
    frame = parse_rob(ROB)
    assert frame is not None
    assert frame.robot_type == "KUKA"
    assert frame.aipos_deg == (10.5, -90.0, 90.25, 0.0, 45.0, -1.5)
    assert frame.aspos_deg is not None
    assert frame.aspos_deg[0] == 10.4
    assert frame.rist_mm_deg == (1502.1, -20.5, 1800.0, 180.0, 0.0, 90.0)
    assert frame.delay_count == 3
    assert frame.ipoc == "4208236"
    other = parse_rob(ROB.replace(b"TYPE=", b"Type="))
    assert other is not None
    assert other.robot_type == "KUKA"


@pytest.mark.parametrize("data", [b"", b"  \r\n\x00", b'<Rob Type="KUKA"/>', b"<Rob></Rob>"])
def test_empty_first_frame_is_dropped(data: bytes) -> None:
    """The empty frame some RSI versions send first parses to None, not an error."""
    assert parse_rob(data) is None


@pytest.mark.parametrize(
    ("data", "why"),
    [
        (b"<Rob><AIPos A1='1'/>", "well-formed"),
        (b'<!DOCTYPE r [<!ENTITY a "aaaa">]><Rob>&a;</Rob>', "does not start with <Rob>"),
        (b"<Rob><!-- c --><IPOC>1</IPOC></Rob>", "DTD"),
        (b"<Sen><IPOC>1</IPOC></Sen>", "does not start with <Rob>"),
        (ROB.replace(b'A2="-90.0"', b'A2="nan"', 1), "not finite"),
        (ROB.replace(b'A2="-90.0"', b'A2="x"', 1), "not a number"),
        (ROB.replace(b' A6="-1.5"/><ASPos', b"/><ASPos", 1), "AIPos.A6 missing"),
        (ROB.replace(b"4208236", b"42 08<"), "well-formed"),
        (ROB.replace(b"4208236", b"a&amp;b"), "IPOC"),
        (ROB.replace(b"<IPOC>4208236</IPOC>", b""), "IPOC> missing"),
        (ROB.replace(b'D="3"', b'D="-1"'), "count"),
        (ROB + b" " * 5000, "exceeds"),
        (b"\xff\xfe<Rob>", "ASCII"),
    ],
)
def test_malformed_rob_raises_protocol_error_with_bytes(data: bytes, why: str) -> None:
    """Each kind of broken datagram raises DriverProtocolError naming it and holding the bytes."""
    with pytest.raises(DriverProtocolError, match=why) as info:
        parse_rob(data)
    assert info.value.data == data[:256]


def _utf16_entity_bomb() -> bytes:
    """The datagram of the report: no ``<!`` byte pair, and 1 MB of A1 once expanded."""

    def body(i: int) -> str:
        return f"&e{i - 1};" * 10 if i else "9" * 10

    levels = "".join(f'<!ENTITY e{i} "{body(i)}">' for i in range(6))
    text = (
        f'<?xml version="1.0" encoding="UTF-16"?><!DOCTYPE Rob [{levels}]>'
        '<Rob><AIPos A1="&e5;" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Rob>'
    )
    return text.encode("utf-16")


@pytest.mark.parametrize(
    ("data", "why"),
    [
        (_utf16_entity_bomb(), "ASCII"),
        (ROB.decode().encode("utf-16-le"), "ASCII"),
        (b"\xef\xbb\xbf" + ROB, "ASCII"),
        (b'<?xml version="1.0"?>' + ROB, "does not start with <Rob>"),
        (ROB.replace(b"<IPOC>", b"<?pi x?><IPOC>"), "processing instruction"),
        (ROB.replace(b"<IPOC>", b"<![CDATA[x]]><IPOC>"), "CDATA"),
        (b"<Robot><IPOC>1</IPOC></Robot>", "does not start with <Rob>"),
        (b"<Rob>" + b"<a/>" * 130 + b"</Rob>", "more than 64 elements"),
        (b"<Rob>" + b"<a>" * 40 + b"</a>" * 40 + b"</Rob>", "nested deeper"),
        (ROB.replace(b"<IPOC>", b"<X><Y/></X><IPOC>"), "nested deeper"),
    ],
)
def test_hostile_markup_is_refused_before_the_parser(data: bytes, why: str) -> None:
    """UTF-16, byte-order marks, declarations, processing instructions, a wrong first
    element, too many elements and nesting are ``RefusedMarkup`` (counted apart by the
    responder), never parsed."""
    with pytest.raises(RefusedMarkup, match=why):
        parse_rob(data)
    assert len(_utf16_entity_bomb()) < 1000


def test_sen_roundtrip_with_stop_and_outputs() -> None:
    """An encoded answer parses back to the same AK (six decimals), Stop, outputs and IPOC."""
    enc = SenEncoder("ImFree", LO, HI, ("SpindleOn", "Feed"), send_stop=True)
    data = enc.encode("4208236", (1.0, -2.5, 0.000001, 3.1234564, -4.0, 0.1), True, (1, 0))
    assert data.startswith(b'<Sen Type="ImFree"><AK A1="1.000000" A2="-2.500000"')
    sen = parse_sen(data, ("SpindleOn", "Feed"))
    assert sen.ak_deg == (1.0, -2.5, 0.000001, 3.123456, -4.0, 0.1)
    assert sen.stop is True
    assert sen.outputs == {"SpindleOn": 1, "Feed": 0}
    assert sen.ipoc == "4208236"
    assert sen.sen_type == "ImFree"
    plain = SenEncoder("ImFree", LO, HI, send_stop=False).encode("7", (0.0,) * 6, True)
    assert b"<Stop>" not in plain
    assert parse_sen(plain).stop is None


def test_encoder_clamps_every_axis_to_axiscorr_on_the_written_digits() -> None:
    """Values beyond AXISCORR are written at the limit, rounded inward, and counted."""
    enc = SenEncoder("ImFree", LO, HI)
    sen = parse_sen(enc.encode("1", (11.0, -6.0, 4.9999999, 1e9, -1e9, 0.12345669), False))
    assert sen.ak_deg == (10.0, -5.0, 5.0, 20.0, -20.0, 0.123456)
    for i in range(6):
        assert LO[i] <= sen.ak_deg[i] <= HI[i]
    assert enc.clamped_count == 1
    with pytest.raises(ValueError, match="finite"):
        enc.encode("1", (float("nan"),) + (0.0,) * 5, False)


def test_rob_encoder_output_parses_back() -> None:
    """The emulator's ``<Rob Type="KUKA">`` parses with the driver's parser."""
    data = RobEncoder().encode("99", (1, 2, 3, 4, 5, 6), (1, 2, 3, 4, 5, 7), (9, 8, 7, 6, 5, 4), 2)
    frame = parse_rob(data)
    assert frame is not None
    assert frame.aipos_deg == (1, 2, 3, 4, 5, 6)
    assert frame.aspos_deg == (1, 2, 3, 4, 5, 7)
    assert frame.rist_mm_deg == (9, 8, 7, 6, 5, 4)
    assert (frame.delay_count, frame.ipoc, frame.robot_type) == (2, "99", "KUKA")


def _mutate(rng: random.Random, seed: bytes) -> bytes:
    data = bytearray(seed)
    for _ in range(rng.randint(1, 8)):
        op = rng.randrange(6)
        pos = rng.randrange(len(data) + 1)
        if op == 0 and data:
            data[min(pos, len(data) - 1)] = rng.randrange(256)
        elif op == 1:
            data[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 2:
            del data[pos : pos + rng.randint(1, 32)]
        elif op == 3:
            token = rng.choice(
                [b"<", b">", b"/>", b'"', b"&", b"&#0;", b"<!", b"<?x?>", b"nan", b"-inf", b"1e999"]
            )
            data[pos:pos] = token
        elif op == 4:
            data = data[:pos]
        else:
            data[pos:pos] = data[rng.randrange(len(data) + 1) :][:64]
    return bytes(data)


def test_fuzz_parsers_raise_only_protocol_errors() -> None:
    """10,000 mutated/random datagrams per direction give a frame, None or DriverProtocolError."""
    rng = random.Random(20261212)
    sen_seed = SenEncoder("ImFree", LO, HI, ("SpindleOn",)).encode("5", (1.0,) * 6, False, (1,))
    outcomes = {"ok": 0, "error": 0}
    wrong_data = 0
    for seed, parse in ((ROB, parse_rob), (sen_seed, lambda d: parse_sen(d, ("SpindleOn",)))):
        for i in range(10_000):
            if i % 10 == 0:
                data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
            else:
                data = _mutate(rng, seed)
            try:
                parse(data)
                outcomes["ok"] += 1
            except DriverProtocolError as exc:
                wrong_data += exc.data != data[:256]
                outcomes["error"] += 1
    assert outcomes["ok"] + outcomes["error"] == 20_000
    assert wrong_data == 0
    assert outcomes["ok"] > 100
    assert outcomes["error"] > 1000
