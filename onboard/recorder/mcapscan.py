"""Walk an MCAP file's records, keeping what verifies and noting what is lost.

The reading half of ``recover`` (see there). MCAP (mcap.dev/spec) is a sequence of
length-prefixed records; messages live in chunks whose uncompressed content carries
a CRC. A chunk is kept when the ``mcap`` library decompresses it and its CRC
verifies; one that does not is a lost stretch, and the walk goes on after it. When
a length field itself is damaged the walk resynchronises on the next record that
verifies, so one flipped bit costs one chunk, never the rest of the file.
"""

from __future__ import annotations

import mmap
import re
import struct
import zlib
from dataclasses import dataclass
from io import BytesIO
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode

from onboard.recorder.lost import LostSpan

MAGIC = b"\x89MCAP0\r\n"
# The record opcodes are the mcap package's (the names below keep the scanner short).
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL = Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL
_OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX = Opcode.MESSAGE, Opcode.CHUNK, Opcode.MESSAGE_INDEX
_OP_CHUNK_INDEX, _OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END = (
    Opcode.CHUNK_INDEX, Opcode.ATTACHMENT, Opcode.METADATA, Opcode.DATA_END)
_KNOWN_OPS = frozenset(int(op) for op in Opcode)
FOOTER_LEN = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
# A chunk claiming more than this uncompressed is damaged (the recorder writes ~256 kB
# chunks, the mcap default is 1 MiB): never let a flipped size field allocate gigabytes.
_MAX_CHUNK_BYTES = 256 * 2**20
# Where resynchronisation looks: a record opcode that can be verified, or the
# compression name of a chunk (found even when the chunk's opcode byte is damaged).
# The name sits 37 bytes into a chunk: opcode, length, three u64 and a u32 before it.
_RESYNC = re.compile(rb"[\x06\x09\x0c\x0f]|\x04\x00\x00\x00zstd|\x03\x00\x00\x00lz4")
_COMPRESSION_AT = 37


# What a damaged record makes the decoders raise (a bad CRC is a ValueError, lz4 raises
# RuntimeError, a cut record EndOfFile, a flipped length struct.error or MemoryError).
DECODE_ERRORS: tuple[type[BaseException], ...] = (
    McapError, ValueError, struct.error, zstandard.ZstdError, RuntimeError, EOFError,
    IndexError, OverflowError, MemoryError,
)


def footer_ok(buf: bytes | mmap.mmap, at: int) -> bool:
    if bytes(buf[at + FOOTER_LEN : at + FOOTER_LEN + 8]) != MAGIC or buf[at] != _OP_FOOTER:
        return False
    (length,) = struct.unpack_from("<Q", buf, at + 1)
    return bool(length == 20)


@dataclass(slots=True)
class ChunkItem:
    pos: int
    end: int
    records_at: int
    records_len: int
    compression: str
    start_ns: int
    end_ns: int
    usize: int
    crc: int
    first_ns: int | None
    last_ns: int | None
    repaired: bool = False  # its opcode or a length field was damaged (its content verified)


@dataclass(slots=True)
class RecordItem:
    kind: str  # message | metadata | attachment
    record: Any


class Scan:
    """Walk the file's records, keeping what verifies and noting what is lost."""

    def __init__(self, data: bytes | mmap.mmap) -> None:
        self.data = data
        self.size = len(data)
        self.items: list[ChunkItem | RecordItem] = []
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.summary_channels: dict[int, Any] = {}
        self.summary_schemas: dict[int, Any] = {}
        self.chunk_index: dict[int, Any] = {}  # chunk offset -> ChunkIndex (verified summary)
        self.lost: list[LostSpan] = []
        self.profile = ""
        self.library = "riverine recover"
        self.header_seen = False
        self.chunk_seen = False
        self._tried: dict[int, ChunkItem | None] = {}
        self._defs: dict[int, list[Any]] = {}  # offset -> schemas/channels of a verified chunk  # offset -> chunk found there (verified once)
        self.data_end_seen = False
        self.footer_seen = False
        self.summary_ok: bool | None = None  # None: the file has no summary
        self.records_read = 0
        self.bad_magic = False
        self._errors = DECODE_ERRORS
        self._lost_chunk: LostSpan | None = None  # message indexes after it describe it

    # -- the walk

    def run(self) -> None:
        data, size = self.data, self.size
        if size < len(MAGIC):
            return
        self.bad_magic = bytes(data[: len(MAGIC)]) != MAGIC
        self._read_summary()
        pos = len(MAGIC)
        while pos < size:
            if pos + 9 > size:
                self._lose(pos, size, "cut inside a record header")
                return
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            end = pos + 9 + length
            # Whatever the opcode says: the opcode is not covered by the chunk's CRC, and
            # a chunk whose 0x06 became 0x07 or 0x0e must not be skipped as an index.
            hit = self._try_chunk(pos) if pos > len(MAGIC) else None
            if hit is not None:
                self._keep_chunk(hit)
                pos = hit.end
                continue
            if op == _OP_CHUNK or op not in _KNOWN_OPS or end > size:
                if op == _OP_CHUNK and end <= size and self._chunk_shape_ok(pos, length):
                    self.chunk_seen = True
                    span = self._lose(pos, end, "chunk CRC mismatch or undecodable data", chunks=1)
                    self._lost_chunk = span
                    pos = end
                    continue
                why = (f"cut short inside a record (opcode 0x{op:02x}, {length} bytes)" if end > size
                       else f"damaged record header (opcode 0x{op:02x}, length {length})")
                pos = self._resync(pos, why)
                continue
            if (op == _OP_DATA_END and length == 4) or (op == _OP_FOOTER and footer_ok(data, pos)):
                self.data_end_seen = op == _OP_DATA_END
                self.footer_seen = op == _OP_FOOTER
                self.records_read += 1
                return
            if self._read_record(op, pos, length):
                self.records_read += 1
                pos = end
                continue
            pos = self._resync(pos, f"unreadable record (opcode 0x{op:02x}, {length} bytes)")

    def _lose(self, start: int, end: int, reason: str, chunks: int = 0) -> LostSpan:
        last = self.lost[-1] if self.lost else None
        if last is not None and last.end == start and last.item_index == len(self.items):
            last.end, last.chunks = end, last.chunks + chunks  # nothing kept in between: one stretch
            if reason not in last.reason:
                last.reason += "; " + reason
            return last
        span = LostSpan(start, end, reason, chunks, item_index=len(self.items))
        self.lost.append(span)
        return span

    def _lands_well(self, end: int) -> bool:
        """A record ending at ``end`` is followed by the end of the file or a record that fits."""
        size = self.size
        if end >= size:
            return end == size
        if end + 9 > size:
            return True  # the file is cut inside the next record's header
        op = self.data[end]
        (length,) = struct.unpack_from("<Q", self.data, end + 1)
        if op in _KNOWN_OPS and end + 9 + length > size:
            return True  # the next record is cut short by the end of the file
        if op in (_OP_MESSAGE_INDEX, _OP_FOOTER) or self._verifies_at(end):
            return True
        # A chunk whole but for its content (its CRC fails: it is reported, not skipped over).
        return op == _OP_CHUNK and self._chunk_shape_ok(end, length)

    def _resync(self, pos: int, reason: str) -> int:
        nxt = self._find_next(pos + 1)
        self._lose(pos, nxt if nxt is not None else self.size, reason)
        return nxt if nxt is not None else self.size

    def _find_next(self, start: int) -> int | None:
        """Offset of the next record that verifies, or None."""
        data = self.data
        p = start
        while True:
            m = _RESYNC.search(data, p)
            if m is None:
                return None
            c = m.start()
            cand = c if m.end() - c == 1 else c - _COMPRESSION_AT
            if cand >= start and self._verifies_at(cand):
                return cand
            p = c + 1

    def _verifies_at(self, pos: int) -> bool:
        if pos + 9 > self.size:
            return False
        op = self.data[pos]
        (length,) = struct.unpack_from("<Q", self.data, pos + 1)
        if op == _OP_DATA_END:
            return length == 4 and pos + 13 <= self.size
        if pos + 9 + length > self.size:
            return self._try_chunk(pos) is not None
        if op == _OP_ATTACHMENT:
            return self._attachment(pos, length) is not None
        if op == _OP_METADATA:
            return self._metadata(pos, length) is not None
        return self._try_chunk(pos) is not None

    # -- chunks

    def _chunk_shape_ok(self, pos: int, length: int) -> bool:
        """The chunk's own length fields agree with the record length (only the content is bad)."""
        b = pos + 9
        if length < 40:
            return False
        (clen,) = struct.unpack_from("<I", self.data, b + 28)
        if clen > 8 or 40 + clen > length:
            return False
        (rlen,) = struct.unpack_from("<Q", self.data, b + 32 + clen)
        return bool(40 + clen + rlen == length)

    def _try_chunk(self, pos: int) -> ChunkItem | None:
        """A chunk at ``pos`` whose CRC verifies, read from its own fields.

        The opcode and the record length are not covered by the CRC; they are not
        trusted: the extent comes from the chunk's records length (or, if that
        field is the damaged one, from the record length).
        """
        if pos in self._tried:
            return self._tried[pos]
        hit = self._try_chunk_at(pos)
        self._tried[pos] = hit
        return hit

    def _try_chunk_at(self, pos: int) -> ChunkItem | None:
        data, size = self.data, self.size
        b = pos + 9
        if b + 40 > size:
            return None
        start_ns, end_ns, usize, crc, clen = struct.unpack_from("<QQQII", data, b)
        if clen > 8 or b + 40 + clen > size:
            return None
        comp = bytes(data[b + 32 : b + 32 + clen])
        if comp not in (b"zstd", b"lz4", b""):
            return None
        (rlen,) = struct.unpack_from("<Q", data, b + 32 + clen)
        (outer,) = struct.unpack_from("<Q", data, pos + 1)
        at = b + 40 + clen
        lengths = {rlen}
        if outer >= 40 + clen:
            lengths.add(outer - 40 - clen)
        if data[pos] != _OP_CHUNK or outer != 40 + clen + rlen:
            framed = self._frame_length(comp, at)  # both lengths may be damaged: ask the codec
            if framed is not None:
                lengths.add(framed)
        # Shortest first: zstd ignores bytes after its frame, so a records length made
        # too long by a flipped bit would verify too, and swallow the chunks after it.
        for n in sorted(lengths):
            if at + n > size or n > _MAX_CHUNK_BYTES:
                continue
            whole = data[pos] == _OP_CHUNK and outer == 40 + clen + n == 40 + clen + rlen
            item = ChunkItem(pos, at + n, at, n, comp.decode(), start_ns, end_ns, usize, crc, None, None,
                             repaired=not whole)
            if crc == 0 and not whole:
                continue  # no CRC to verify against: only a chunk that is whole in every field
            defs = self._verify(item)
            if defs is None:
                continue
            self._defs[pos] = defs
            return item
        return None

    def _frame_length(self, comp: bytes, at: int) -> int | None:
        """Length of the compressed frame starting at ``at`` (the codec knows where it ends)."""
        if comp == b"zstd":
            dec: Any = zstandard.ZstdDecompressor().decompressobj()
        elif comp == b"lz4":
            import lz4.frame  # type: ignore[import-untyped]

            dec = lz4.frame.LZ4FrameDecompressor()
        else:
            return None
        step = 64 * 1024
        out = 0
        p = at
        try:
            while p < self.size and out <= _MAX_CHUNK_BYTES and not dec.eof:
                piece = self.data[p : min(p + step, self.size)]
                out += len(dec.decompress(piece))
                p += len(piece)
        except DECODE_ERRORS:
            return None
        if not dec.eof:
            return None
        return p - len(dec.unused_data) - at

    def _chunk(self, item: ChunkItem) -> Any:
        """The ``mcap`` Chunk record at ``item``, or None if a size field claims too much."""
        from mcap.records import Chunk

        raw = bytes(self.data[item.records_at : item.records_at + item.records_len])
        if item.compression == "zstd":
            try:
                declared = zstandard.frame_content_size(raw)
            except zstandard.ZstdError:
                return None
            if declared > _MAX_CHUNK_BYTES or (declared == -1 and item.usize > _MAX_CHUNK_BYTES):
                return None  # a damaged size field: do not allocate what it claims
        return Chunk(compression=item.compression, data=raw, message_end_time=item.end_ns,
                     message_start_time=item.start_ns, uncompressed_crc=item.crc,
                     uncompressed_size=item.usize)

    def _verify(self, item: ChunkItem) -> list[Any] | None:
        """The chunk's schemas and channels if it verifies (decompressed and CRC-checked by ``mcap``).

        Messages are not decoded here (that is the rebuild's job, once): only their
        log times are read, for the report.
        """
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema
        from mcap.stream_reader import get_chunk_data_stream

        chunk = self._chunk(item)
        if chunk is None:
            return None
        try:
            stream, n = get_chunk_data_stream(chunk, validate_crc=True)
            body = stream.read(n)
        except self._errors:
            return None
        defs: list[Any] = []
        first = last = None
        pos = 0
        try:
            while pos + 9 <= n:
                op = body[pos]
                (length,) = struct.unpack_from("<Q", body, pos + 1)
                if op == _OP_MESSAGE and length >= 14:
                    (t,) = struct.unpack_from("<Q", body, pos + 9 + 6)
                    first = t if first is None or t < first else first
                    last = t if last is None or t > last else last
                elif op in (_OP_SCHEMA, _OP_CHANNEL):
                    rs = ReadDataStream(BytesIO(body[pos + 9 : pos + 9 + length]))
                    defs.append(Schema.read(rs) if op == _OP_SCHEMA else Channel.read(rs))
                pos += 9 + length
        except self._errors:
            return None
        if pos != n:
            return None
        item.first_ns, item.last_ns = first, last
        return defs

    def chunk_records(self, item: ChunkItem) -> list[Any] | None:
        """The chunk's records via ``mcap`` (decompressed, CRC checked), None if it does not verify."""
        from mcap.stream_reader import breakup_chunk

        chunk = self._chunk(item)
        if chunk is None:
            return None
        try:
            return breakup_chunk(chunk, validate_crc=True)
        except self._errors:
            return None

    def _keep_chunk(self, item: ChunkItem) -> None:
        from mcap.records import Channel, Schema

        for rec in self._defs.pop(item.pos, []):
            if isinstance(rec, Schema):
                self.schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                self.channels.setdefault(rec.id, rec)
        self.items.append(item)
        self.records_read += 1
        self.chunk_seen = True
        self._lost_chunk = None

    # -- other records

    def _stream(self, pos: int, length: int) -> Any:
        from mcap.data_stream import ReadDataStream

        return ReadDataStream(BytesIO(bytes(self.data[pos + 9 : pos + 9 + length])))

    def _read_record(self, op: int, pos: int, length: int) -> bool:
        """Parse one record outside a chunk; False if it does not parse (resynchronise)."""
        from mcap.records import Channel, Header, Message, MessageIndex, Schema

        try:
            if op == _OP_MESSAGE_INDEX:
                stream = self._stream(pos, length)
                idx = MessageIndex.read(stream)
                if stream.count != length or not self._lands_well(pos + 9 + length):
                    return False
                if self._lost_chunk is not None and idx.records:
                    span = self._lost_chunk
                    span.indexed[idx.channel_id] += len(idx.records)
                    times = [t for t, _off in idx.records]
                    span.first_ns = min(times + ([span.first_ns] if span.first_ns is not None else []))
                    span.last_ns = max(times + ([span.last_ns] if span.last_ns is not None else []))
                    span.exact_times = True
                return True
            self._lost_chunk = None
            stream = self._stream(pos, length)
            if op == _OP_HEADER:
                h = Header.read(stream)
                self.profile, self.library, self.header_seen = h.profile, h.library, True
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                # Outside chunks these carry no CRC. A chunked file has none there (the
                # writer puts them in chunks): one seen after a chunk is a damaged
                # opcode (a message index turned into a "message"), not data.
                if self.chunk_seen:
                    return False
                if op == _OP_SCHEMA:
                    sc = Schema.read(stream)
                    self.schemas.setdefault(sc.id, sc)
                elif op == _OP_CHANNEL:
                    c = Channel.read(stream)
                    self.channels.setdefault(c.id, c)
                else:
                    self.items.append(RecordItem("message", Message.read(stream, length)))
            elif op == _OP_ATTACHMENT:
                a = self._attachment(pos, length)
                if a is None:
                    return False
                self.items.append(RecordItem("attachment", a))
            elif op == _OP_METADATA:
                md = self._metadata(pos, length)
                if md is None:
                    return False
                self.items.append(RecordItem("metadata", md))
            else:
                # Other records (indexes, statistics) are rebuilt; unknown ones are skipped,
                # unless their length is what is damaged (it would skip good chunks).
                return self._lands_well(pos + 9 + length)
        except self._errors:
            return False
        return op in (_OP_ATTACHMENT, _OP_METADATA) or stream.count == length

    def _attachment(self, pos: int, length: int) -> Any:
        from mcap.records import Attachment

        if length < 4 or pos + 9 + length > self.size:
            return None
        body = bytes(self.data[pos + 9 : pos + 9 + length])
        (crc,) = struct.unpack_from("<I", body, len(body) - 4)
        if crc and zlib.crc32(body[:-4]) != crc:
            return None
        try:
            stream = self._stream(pos, length)
            a = Attachment.read(stream)
        except self._errors:
            return None
        return a if stream.count == length else None

    def _metadata(self, pos: int, length: int) -> Any:
        from mcap.records import Metadata

        if pos + 9 + length > self.size:
            return None
        try:
            stream = self._stream(pos, length)
            md = Metadata.read(stream)
        except self._errors:
            return None
        return md if stream.count == length else None  # no CRC: its lengths must agree

    # -- the summary (used only when its CRC verifies)

    def _read_summary(self) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, ChunkIndex, Schema

        data, size = self.data, self.size
        at = size - 8 - FOOTER_LEN
        if at < len(MAGIC) or not footer_ok(data, at):
            return
        summary_start, _offsets, crc = struct.unpack_from("<QQI", data, at + 9)
        start = summary_start or at
        if not len(MAGIC) <= start <= at:
            self.summary_ok = False
            return
        if crc and zlib.crc32(bytes(data[start : at + 25])) != crc:
            self.summary_ok = False
            return
        self.summary_ok = True
        pos = start
        while pos + 9 <= at:
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            if pos + 9 + length > at:
                return
            stream = ReadDataStream(BytesIO(bytes(data[pos + 9 : pos + 9 + length])))
            try:
                if op == _OP_SCHEMA:
                    s = Schema.read(stream)
                    self.summary_schemas[s.id] = s
                elif op == _OP_CHANNEL:
                    c = Channel.read(stream)
                    self.summary_channels[c.id] = c
                elif op == _OP_CHUNK_INDEX:
                    ci = ChunkIndex.read(stream)
                    self.chunk_index[ci.chunk_start_offset] = ci
            except self._errors:
                return
            pos += 9 + length

    # -- results

    def intact(self) -> bool:
        return (not self.bad_magic and not self.lost and self.footer_or_end()
                and not any(isinstance(i, ChunkItem) and i.repaired for i in self.items)
                and self.summary_ok is not False)

    def footer_or_end(self) -> bool:
        return (self.data_end_seen or self.footer_seen) and footer_ok(self.data, self.size - 8 - FOOTER_LEN)

    def finish(self) -> None:
        """Put times and topics on what was lost, and fill in channels only the summary knew."""
        for cid, c in self.summary_channels.items():
            self.channels.setdefault(cid, c)
        for sid, s in self.summary_schemas.items():
            self.schemas.setdefault(sid, s)
        for span in self.lost:
            if not span.exact_times:
                indexed = [ci for off, ci in self.chunk_index.items() if span.start <= off < span.end]
                if indexed:
                    span.first_ns = min(ci.message_start_time for ci in indexed)
                    span.last_ns = max(ci.message_end_time for ci in indexed)
                    span.exact_times = True
                else:
                    span.first_ns = _last_time(self.items[: span.item_index])
                    span.last_ns = _first_time(self.items[span.item_index :])
            span.topics = {self._topic(cid): n for cid, n in span.indexed.items()}

    def _topic(self, cid: int) -> str:
        c = self.channels.get(cid)
        return c.topic if c is not None else f"channel {cid}"


def _last_time(items: list[ChunkItem | RecordItem]) -> int | None:
    for it in reversed(items):
        t = it.last_ns if isinstance(it, ChunkItem) else getattr(it.record, "log_time", None)
        if t is not None:
            return int(t)
    return None


def _first_time(items: list[ChunkItem | RecordItem]) -> int | None:
    for it in items:
        t = it.first_ns if isinstance(it, ChunkItem) else getattr(it.record, "log_time", None)
        if t is not None:
            return int(t)
    return None


def scan_file(data: bytes | mmap.mmap) -> Scan:
    s = Scan(data)
    s.run()
    s.finish()
    return s
