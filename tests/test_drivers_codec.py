"""The pure NMEA codec: round trips, checksums, framing rules, sounder fields."""

from __future__ import annotations

import pytest

from drivers.errors import ChecksumError, SentenceFormatError
from drivers.nmea import MAX_LINE_BYTES, LineFramer, NmeaDecoder, Sentence, parse_sentence
from drivers.sounder import Dbs, Dbt, Dpt, Mtw, decode_sounder, format_number

MESSAGES = [
    Dpt("SD", 12.3, 0.5),
    Dpt("II", 4.0, -1.2, 100.0),
    Dpt("SD", None, 0.5),
    Dbt("SD", 40.4, 12.3, 6.7),
    Dbt("GP", None, 1.25, None),
    Dbs("SD", 41.0, 12.5, 6.8),
    Mtw("YX", 14.75),
    Mtw("SD", -0.5),
    Dpt("SD", 1e-7, 1e21),
]


def _parse(wire: bytes) -> Sentence:
    assert wire.endswith(b"\r\n")
    return parse_sentence(wire[:-2])


@pytest.mark.parametrize("msg", MESSAGES, ids=repr)
def test_round_trip(msg: Dpt | Dbt | Dbs | Mtw) -> None:
    assert decode_sounder(_parse(msg.to_bytes())) == msg


def test_known_sentences_from_real_units() -> None:
    # Checksums computed independently (the standard's XOR); the talker is free.
    assert decode_sounder(parse_sentence(b"$SDDPT,2.4,0.6*57")) == Dpt("SD", 2.4, 0.6)
    dbt = decode_sounder(parse_sentence(b"$SDDBT,7.8,f,2.4,M,1.3,F*0D"))
    assert dbt == Dbt("SD", 7.8, 2.4, 1.3)
    assert decode_sounder(parse_sentence(b"$IIMTW,18.5,C*1F")) == Mtw("II", 18.5)


def test_dbt_metres_falls_back_to_feet_and_fathoms() -> None:
    assert Dbt("SD", 10.0, None, None).metres() == pytest.approx(3.048)
    assert Dbt("SD", None, None, 2.0).metres() == pytest.approx(3.6576)
    assert Dbt("SD", None, None, None).metres() is None


def test_sentence_round_trip_and_parts() -> None:
    s = Sentence("PRVNS", ("1", "15.0", "30", "SS_1.xtf", "00"))
    back = _parse(s.to_bytes())
    assert back == s
    assert (back.talker, back.kind, back.proprietary) == ("P", "RVNS", True)
    assert back.raw == s.to_bytes()[:-2].decode()
    std = _parse(Dpt("SD", 1.0).to_bytes())
    assert (std.talker, std.kind) == ("SD", "DPT")


def test_checksum_wrong_missing_and_lowercase() -> None:
    with pytest.raises(ChecksumError, match="expected 57, got 00"):
        parse_sentence(b"$SDDPT,2.4,0.6*00")
    with pytest.raises(ChecksumError, match="missing"):
        parse_sentence(b"$SDDPT,2.4,0.6")
    assert parse_sentence(b"$SDDPT,2.4,0.6", require_checksum=False).has_checksum is False
    # A present checksum is verified even when not required.
    with pytest.raises(ChecksumError):
        parse_sentence(b"$SDDPT,2.4,0.6*58", require_checksum=False)
    # Hex digits in either case.
    assert parse_sentence(b"$GPXTE,A,A,,,N*3c").fields == ("A", "A", "", "", "N")


@pytest.mark.parametrize(
    "frame",
    [b"$SD\x00DPT,1*00", b"$SDDPT,\xff*00", b"$s*00", b"$,1,2", b"$SDDPT,1*5"],
)
def test_bad_frames_raise_protocol_errors(frame: bytes) -> None:
    with pytest.raises((ChecksumError, SentenceFormatError)):
        parse_sentence(frame, require_checksum=False)


@pytest.mark.parametrize(
    "frame",
    [b"$SDDPT,nan,0.5", b"$SDDPT,1e3,0.5", b"$SDDPT,abc", b"$SDDBT,1,x,2,M,3,F", b"$SDDBT,1,f"],
)
def test_bad_fields_name_the_field(frame: bytes) -> None:
    s = parse_sentence(frame, require_checksum=False)
    with pytest.raises(SentenceFormatError, match=s.address):
        decode_sounder(s)


def test_unknown_types_are_none_not_errors() -> None:
    assert decode_sounder(parse_sentence(b"$GPGGA,1,2", require_checksum=False)) is None
    assert decode_sounder(parse_sentence(b"$PRVNS,1,2", require_checksum=False)) is None


def test_format_number_round_trips_exactly() -> None:
    for v in (0.1, 1 / 3, 123456789.123, 5e-324, 1e22, -0.0, 42.0):
        assert float(format_number(v)) == v
        assert "e" not in format_number(v)


def test_framer_resynchronises_and_counts_garbage() -> None:
    f = LineFramer()
    good = Dpt("SD", 3.0, 0.5).to_bytes()
    frames = f.feed(b"\x00\x00ab$SDD" + good + b"zz\r\n" + good)
    assert frames == [good[:-2], good[:-2]]
    # "\x00\x00ab" outside a frame, "$SDD" cut short by the next '$', "zz" after a frame
    assert f.garbage_bytes == 4 + 4 + 2
    assert f.partial_dropped == 1


def test_framer_accepts_long_lines_up_to_the_limit_then_drops() -> None:
    f = LineFramer()
    fields = ",".join(["1"] * 200)
    ok = Sentence("PXXXX", tuple(fields.split(","))).to_bytes()[: MAX_LINE_BYTES - 10] + b"\r\n"
    assert len(ok) - 2 <= MAX_LINE_BYTES
    assert f.feed(ok) == [ok[:-2]]
    huge = b"$SDDPT," + b"9" * 10_000 + b"\r\n"
    good = Dpt("SD", 3.0).to_bytes()
    # fed in chunks: memory must stay bounded, the next sentence must come through
    out = []
    for i in range(0, len(huge + good), 333):
        out += f.feed((huge + good)[i : i + 333])
        assert f.pending_bytes <= MAX_LINE_BYTES
    assert out == [good[:-2]]
    assert f.overlong == 1
    assert f.garbage_bytes == len(huge) - 2


def test_decoder_counts_instead_of_raising() -> None:
    d = NmeaDecoder()
    good = Dpt("SD", 3.0, 0.5).to_bytes()
    bad_sum = good.replace(b"*", b"0*")
    no_sum = b"$SDDPT,3.0,0.5\r\n"
    out = d.feed(good + bad_sum + no_sum + b"$SD\x01PT,1*00\r\n" + good)
    assert len(out) == 2 and d.sentences == 2
    assert d.checksum_errors == 2
    assert d.format_errors == 1
    lenient = NmeaDecoder(require_checksum=False)
    assert len(lenient.feed(no_sum)) == 1


def test_cr_only_and_lf_only_terminators() -> None:
    f = LineFramer()
    good = Dpt("SD", 3.0).to_bytes()[:-2]
    assert f.feed(good + b"\r" + good + b"\n" + good + b"\r\n") == [good] * 3
    assert f.garbage_bytes == 0
