"""An MCAP file written a chunk at a time from batches of already-encoded messages.

The ``mcap`` package's ``Writer.add_message`` builds a record object, updates its statistics and
indexes and packs five fields with ``struct``, one message at a time: about 11 µs a message on our
machine, more than a whole control tick may spend on logging.  Here a chunk's message records are
packed in one go: the fixed 31-byte record headers (opcode, length, channel, sequence, log and
publish time) of every message as one numpy structured array, interleaved with the message bytes
by one ``bytes.join``; each channel's message index is one numpy array.  Every other record
(header, schema, channel, metadata, chunk, chunk index, statistics, summary offsets, footer) is
still written by ``mcap.records``, so the layout is the library's and any MCAP reader
(``mcap``, Foxglove) reads the file with its indexes and CRCs.

Layout: magic, header, then the data section: metadata records as they come, chunks as they fill
(each holds the schemas and channels first used in it, then its messages, and is followed by its
message indexes), data end with the data-section CRC; then the summary (schemas, channels,
statistics, chunk indexes, metadata indexes, summary offsets) and the footer.

Crash safety: a chunk reaches the file (and the OS: the stream is flushed) as soon as the messages
handed over since the last one reach ``chunk_size`` bytes; a killed process loses only those.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import IO, Sequence

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
# One message record's header: opcode, record length, then the Message fields before the data.
_MESSAGE_HEADER = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                            ("log_time", "<u8"), ("publish_time", "<u8")])
_HEADER_BYTES = _MESSAGE_HEADER.itemsize  # 31: 1 + 8 + 22 bytes of fixed message fields
assert _HEADER_BYTES == 31


def compressor(name: str):
    """``bytes -> bytes`` for a chunk compression name MCAP knows ("zstd", "lz4", "")."""
    if name == "zstd":
        import zstandard

        # Level 1: twice as fast as the default 3 on run logs and about as small (JSON numbers).
        return zstandard.ZstdCompressor(level=1).compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if name == "":
        return lambda data: data
    raise ValueError(f"unknown MCAP chunk compression {name!r}")


class ChunkedMcap:
    """Writes one MCAP file; messages arrive in batches (``add``) and leave in chunks."""

    def __init__(self, stream: IO[bytes], *, chunk_size: int, compression: str, library: str,
                 profile: str = "") -> None:
        self._stream = stream
        self._chunk_size = int(chunk_size)
        self._compression = compression
        self._compress = compressor(compression)
        self._pos = 0
        self._crc = 0  # data-section CRC: every byte from the magic to the end of the last chunk
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._preamble = RecordBuilder()  # schemas and channels not yet in a chunk
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_counts: dict[int, int] = defaultdict(int)
        self._message_start = None
        self._message_end = 0
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray, list[bytes]]] = []
        self._pending_bytes = 0
        self._emit(MAGIC)
        rb = RecordBuilder()
        Header(profile=profile, library=library).write(rb)
        self._emit(rb.end())
        stream.flush()

    def _emit(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)
        self._crc = zlib.crc32(data, self._crc)

    # -- registration and metadata (rare) ---------------------------------------------------

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        self._schemas[sid] = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._schemas[sid].write(self._preamble)
        return sid

    def channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        cid = len(self._channels) + 1
        self._channels[cid] = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                      metadata={}, schema_id=schema_id)
        self._channels[cid].write(self._preamble)
        return cid

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record in the data section now (between chunks), indexed in the summary."""
        rb = RecordBuilder()
        Metadata(name=name, metadata=data).write(rb)
        record = rb.end()
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record), name=name))
        self._emit(record)
        self._stream.flush()

    # -- messages ---------------------------------------------------------------------------

    def add(self, channel: np.ndarray, log_time: np.ndarray, sequence: np.ndarray, data: Sequence[bytes]) -> None:
        """A batch of messages (in the order they are to be read); a chunk is written once the
        pending messages reach ``chunk_size`` bytes."""
        if not data:
            return
        self._pending.append((channel, log_time, sequence, list(data)))
        self._pending_bytes += sum(map(len, data))
        if self._pending_bytes >= self._chunk_size:
            self.flush()

    def flush(self) -> None:
        """Write the pending messages as one chunk (none pending: nothing) and flush the stream."""
        if not self._pending:
            return
        if len(self._pending) == 1:
            channel, log_time, sequence, data = self._pending[0]
        else:
            channel = np.concatenate([p[0] for p in self._pending])
            log_time = np.concatenate([p[1] for p in self._pending])
            sequence = np.concatenate([p[2] for p in self._pending])
            data = [d for p in self._pending for d in p[3]]
        self._pending, self._pending_bytes = [], 0
        self._write_chunk(np.asarray(channel, np.uint16), np.asarray(log_time, np.uint64),
                          np.asarray(sequence, np.uint32), data)
        self._stream.flush()

    def _write_chunk(self, channel: np.ndarray, log_time: np.ndarray, sequence: np.ndarray,
                     data: list[bytes]) -> None:
        n = len(data)
        lengths = np.fromiter(map(len, data), dtype=np.int64, count=n)
        head = np.empty(n, dtype=_MESSAGE_HEADER)
        head["op"] = Opcode.MESSAGE
        head["length"] = lengths + (_HEADER_BYTES - 9)
        head["channel"] = channel
        head["sequence"] = sequence
        head["log_time"] = log_time
        head["publish_time"] = log_time
        hb = head.tobytes()
        parts: list[bytes] = [b""] * (2 * n)
        parts[0::2] = [hb[i:i + _HEADER_BYTES] for i in range(0, n * _HEADER_BYTES, _HEADER_BYTES)]
        parts[1::2] = data
        preamble = self._preamble.end()
        records = preamble + b"".join(parts)
        # where each message record starts inside the chunk's records (for the message indexes)
        offsets = np.empty(n, dtype=np.uint64)
        offsets[0] = len(preamble)
        np.cumsum(lengths[:-1] + _HEADER_BYTES, out=offsets[1:])
        offsets[1:] += np.uint64(len(preamble))
        start, end = int(log_time.min()), int(log_time.max())
        packed = self._compress(records)
        rb = RecordBuilder()
        Chunk(compression=self._compression, data=packed, message_start_time=start, message_end_time=end,
              uncompressed_crc=zlib.crc32(records), uncompressed_size=len(records)).write(rb)
        chunk_record = rb.end()
        chunk_start = self._pos
        self._emit(chunk_record)
        index_start = self._pos
        # every channel's message index at once: entries grouped by channel, in message order
        by_channel = np.argsort(channel, kind="stable")
        entries = np.empty((n, 2), dtype="<u8")
        entries[:, 0] = log_time[by_channel]
        entries[:, 1] = offsets[by_channel]
        body = entries.tobytes()
        ids, counts = np.unique(channel, return_counts=True)
        index_offsets: dict[int, int] = {}
        blobs = []
        at, row = index_start, 0
        for cid, k in zip(ids.tolist(), counts.tolist()):
            size = 16 * k
            record = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + size, cid, size) + body[16 * row:16 * row + size]
            index_offsets[cid] = at
            at += len(record)
            row += k
            blobs.append(record)
            self._message_counts[cid] += k
        self._emit(b"".join(blobs))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=len(chunk_record), message_index_offsets=index_offsets,
            message_index_length=at - index_start, compression=self._compression,
            compressed_size=len(packed), uncompressed_size=len(records)))
        self._message_start = start if self._message_start is None else min(self._message_start, start)
        self._message_end = max(self._message_end, end)

    # -- the end ----------------------------------------------------------------------------

    def finish(self) -> None:
        """The last chunk, data end, summary and footer (the stream stays open)."""
        self.flush()
        rb = RecordBuilder()
        DataEnd(data_section_crc=self._crc).write(rb)
        self._emit(rb.end())
        summary_start = self._pos
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records) -> None:
            begin = sb.count
            for r in records:
                r.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=sb.count - begin))

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=0, channel_count=len(self._channels),
            channel_message_counts=dict(self._message_counts), chunk_count=len(self._chunk_indexes),
            message_count=sum(self._message_counts.values()),
            message_end_time=self._message_end, message_start_time=self._message_start or 0,
            metadata_count=len(self._metadata_indexes), schema_count=len(self._schemas))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        self._stream.write(summary)
        fb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(fb)
        self._stream.write(fb.end() + MAGIC)
        self._stream.flush()
