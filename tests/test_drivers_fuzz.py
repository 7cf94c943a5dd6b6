"""Property tests of the NMEA codec: garbage, interleaving, arbitrary chunking."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.errors import SentenceFormatError
from drivers.nmea import MAX_LINE_BYTES, NmeaDecoder, Sentence, parse_sentence
from drivers.sounder import Dbs, Dbt, Dpt, Mtw, decode_sounder

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

talkers = st.text(alphabet="ABCDEFGHIJKLMNOQRSTUVWXYZ", min_size=2, max_size=2)  # no 'P' first
# Sounder values as sounders print them (a few decimals): a float like 5e-324 has
# no short fixed-point form and would exceed the documented line limit.
values = st.one_of(
    st.none(), st.floats(-1e5, 1e5, allow_nan=False).map(lambda v: round(v, 4))
)
messages = st.one_of(
    st.builds(Dpt, talkers, values, values, values),
    st.builds(Dbt, talkers, values, values, values),
    st.builds(Dbs, talkers, values, values, values),
    st.builds(Mtw, talkers, values),
)
field_text = st.text(alphabet="ABCXYZ0123456789.-_ ", max_size=12)
proprietary = st.builds(
    lambda mfr, fields: Sentence("P" + mfr, tuple(fields)),
    st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ", min_size=3, max_size=4),
    st.lists(field_text, max_size=6),
)
# Garbage that cannot start a frame: anything but '$' and '!' (CR, LF, NUL allowed).
inert_garbage = st.binary(max_size=40).map(lambda b: b.replace(b"$", b"").replace(b"!", b""))


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:], strict=False)]


def feed_all(decoder: NmeaDecoder, chunks: list[bytes]) -> list[Sentence]:
    out: list[Sentence] = []
    for c in chunks:
        out += decoder.feed(c)
    return out


@SETTINGS
@given(st.binary(max_size=2000), st.lists(st.integers(0, 4000), max_size=30))
def test_random_bytes_never_raise_and_every_byte_is_accounted(data: bytes, cuts: list[int]) -> None:
    d = NmeaDecoder(require_checksum=False)
    for chunk in chunked(data, cuts):
        d.feed(chunk)
        assert d.framer.pending_bytes <= MAX_LINE_BYTES
    f = d.framer
    assert f.garbage_bytes + f.frame_bytes + f.delimiter_bytes + f.pending_bytes == len(data)
    assert d.sentences + d.checksum_errors + d.format_errors == f.frames


@SETTINGS
@given(
    st.lists(st.tuples(inert_garbage, st.one_of(messages, proprietary)), max_size=25),
    inert_garbage,
    st.lists(st.integers(0, 10_000), max_size=40),
)
def test_valid_sentences_between_garbage_are_parsed_exactly_once(
    pairs: list[tuple[bytes, Dpt | Dbt | Dbs | Mtw | Sentence]], tail: bytes, cuts: list[int]
) -> None:
    stream = b"".join(g + m.to_bytes() for g, m in pairs) + tail
    d = NmeaDecoder()
    out = feed_all(d, chunked(stream, cuts))
    expected = [m if isinstance(m, Sentence) else m.to_sentence() for _, m in pairs]
    assert out == expected
    decoded = [decode_sounder(s) for s in out]
    assert [m for m in decoded if m is not None] == [
        m for _, m in pairs if not isinstance(m, Sentence)
    ]


@SETTINGS
@given(
    st.lists(st.tuples(st.binary(max_size=60), messages), max_size=20),
    st.lists(st.integers(0, 10_000), max_size=40),
)
def test_any_garbage_never_hides_a_terminated_sentence(
    pairs: list[tuple[bytes, Dpt | Dbt | Dbs | Mtw]], cuts: list[int]
) -> None:
    # Garbage may now contain '$' and '!' (even a valid-looking sentence by chance):
    # every planted sentence must still come out, in order.
    stream = b"".join(g + m.to_bytes() for g, m in pairs)
    out = feed_all(NmeaDecoder(), chunked(stream, cuts))
    expected = [m.to_sentence() for _, m in pairs]
    it = iter(out)
    assert all(any(s == e for s in it) for e in expected), "a planted sentence was lost"


@SETTINGS
@given(st.binary(min_size=1, max_size=120))
def test_decode_of_any_frame_raises_only_protocol_errors(body: bytes) -> None:
    frame = b"$" + body.replace(b"$", b"").replace(b"!", b"").replace(b"\r", b"").replace(b"\n", b"")
    try:
        s = parse_sentence(frame, require_checksum=False)
    except (SentenceFormatError, ValueError):
        return
    try:
        decode_sounder(s)
    except SentenceFormatError:
        pass


@pytest.mark.parametrize("size", [1, 7, 4096])
def test_one_byte_at_a_time_and_many_per_read(size: int) -> None:
    msgs = [Dpt("SD", i / 10, 0.5) for i in range(100)]
    stream = b"".join(m.to_bytes() for m in msgs)
    d = NmeaDecoder()
    out = feed_all(d, [stream[i : i + size] for i in range(0, len(stream), size)])
    assert [decode_sounder(s) for s in out] == msgs
    assert d.framer.garbage_bytes == 0


def reference_frames(data: bytes, limit: int) -> list[bytes]:
    """The framing rules, written the obvious way: one byte at a time."""
    frames: list[bytes] = []
    line: bytearray | None = None
    for b in data:
        if b in b"$!":
            line = bytearray([b])
        elif b in b"\r\n":
            if line is not None:
                frames.append(bytes(line))
            line = None
        elif line is not None:
            line.append(b)
            if len(line) > limit:
                line = None
    return frames


@SETTINGS
@given(
    st.lists(
        st.one_of(st.binary(max_size=50), messages.map(lambda m: m.to_bytes()),
                  st.sampled_from([b"$", b"!", b"\r", b"\n", b"*", b"\x00" * 300])),
        max_size=30,
    ),
    st.lists(st.integers(0, 10_000), max_size=40),
    st.sampled_from([16, 64, MAX_LINE_BYTES]),
)
def test_framer_matches_a_byte_at_a_time_reference(
    parts: list[bytes], cuts: list[int], limit: int
) -> None:
    from drivers.nmea import LineFramer

    data = b"".join(parts)
    framer = LineFramer(limit)
    got: list[bytes] = []
    for chunk in chunked(data, cuts):
        got += framer.feed(chunk)
    assert got == reference_frames(data, limit)


@SETTINGS
@given(st.lists(st.text(alphabet="01AR.-xyz,F9 ", max_size=8), max_size=8))
def test_sidescan_mapping_raises_only_format_errors(fields: list[str]) -> None:
    from drivers.sidescan import SidescanMapping

    s = Sentence("PRVNS", tuple(fields))
    try:
        status = SidescanMapping().decode(s)
    except SentenceFormatError:
        return
    assert status.recording in (True, False, None)
