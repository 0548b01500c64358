"""Reading only what a report uses from a run's log: five of its fourteen topics.

A run.mcap holds six 50 Hz topics, four 10 Hz ones and the 3D scenes; the report's series
(``report.series.run_series``) need the robot and reference poses, the planner's estimate and
solver records, and the reference path.

Why a scan of our own: ``read_run(path, topics=...)`` goes through the ``mcap`` package's
``iter_messages``, which turns every record of every chunk into a Python object (``breakup_chunk``)
and merges the chunks through a heap in log-time order, then drops the nine topics it was not
asked for: on a sine log that is 0.2 s of the 0.26 s a read takes, two thirds of it spent on
messages the report never looks at.  ``read_report_log`` instead walks each chunk's decompressed
records with ``struct`` and builds a ``Message`` only for a channel it wants; the messages go, in
file order, to the same collector ``read_run`` fills (``sphere_track.log.reader._Collector``),
which turns rows into frames and sorts each frame by time, stable (its JSON decoded by orjson).  mcap's log-time order breaks
ties by file position, so both orders sort to the same frames (tests/test_paper_pool.py compares
them on real runs).  Anything this scan does not expect (no summary: a file cut short; an unknown
compression; a bad CRC; a record running past its chunk) sends the file to ``read_run``, which
recovers a cut file's complete chunks.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from pathlib import Path

import orjson

from sphere_track.log import RunLog, read_run
from sphere_track.log import reader
from sphere_track.log import schemas as sc
from sphere_track.report.series import POSE, REFERENCE, SOLVER, UNCERTAINTY

REFERENCE_PATH = "/reference/path"
REPORT_TOPICS = (POSE, REFERENCE, UNCERTAINTY, SOLVER, REFERENCE_PATH)

_MESSAGE_OP = 0x05  # MCAP opcodes (mcap.opcode.Opcode.MESSAGE)
_RECORD_HEAD = struct.Struct("<BQ")        # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQQ")     # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<BQQQQII")    # opcode, length, start, end, uncompressed size, crc, len(compression)


class _Unexpected(Exception):
    """The fast scan met something it does not handle; ``read_run`` reads the file instead."""


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.decompress(data, size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise _Unexpected(f"chunk compression {compression!r}")


def _chunk_records(f, offset: int, length: int) -> bytes:
    """The decompressed records of the chunk record at ``offset`` (``length`` bytes long), its
    CRC checked as ``read_run`` does (``validate_crcs=True``)."""
    f.seek(offset)
    raw = f.read(length)
    if len(raw) < _CHUNK_HEAD.size:
        raise _Unexpected("short chunk")
    op, _, _, _, size, crc, n_comp = _CHUNK_HEAD.unpack_from(raw, 0)
    if op != 0x06:
        raise _Unexpected("chunk index points at no chunk")
    at = _CHUNK_HEAD.size
    compression = raw[at:at + n_comp].decode("utf-8")
    at += n_comp
    (n_data,) = struct.unpack_from("<Q", raw, at)
    at += 8
    data = _decompress(compression, raw[at:at + n_data], size)
    if len(data) != size or (crc != 0 and zlib.crc32(data) != crc):
        raise _Unexpected("chunk CRC or size mismatch")
    return data


class _Collector(reader._Collector):
    """``read_run``'s collector (rows → frames, each sorted by time), decoding a message's JSON
    with orjson: the same values (both parse a number to the nearest double) in a fifth of the
    time, 50 of the 170 ms this scan otherwise spends on a sine log.  A message orjson refuses
    (``NaN`` spelt out, which the writer never does) raises, and ``read_run`` reads the file."""

    def message(self, schema, channel, message) -> None:  # reader._Collector.message but the decoder
        if channel.message_encoding != sc.MESSAGE_ENCODING or channel.topic not in self.topics:
            return
        row = {"t_ns": message.log_time}
        row.update(reader._row(schema.name if schema else "", orjson.loads(message.data)))
        self.rows.setdefault(channel.topic, []).append(row)
        self.n_messages += 1


def _read_wanted(path: Path, topics: Iterable[str]) -> RunLog:
    """The fast path for a file closed properly: its summary's chunk indexes, each chunk's
    messages of the wanted channels only."""
    from mcap.reader import make_reader
    from mcap.records import Message

    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()  # raises on a missing or garbled footer
        if summary is None:
            raise _Unexpected("no summary")
        col = _Collector(topics)
        wanted = {cid: ch for cid, ch in summary.channels.items() if ch.topic in col.topics}
        schemas = summary.schemas
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):  # file order
            if ci.message_index_offsets and not any(cid in wanted for cid in ci.message_index_offsets):
                continue  # the chunk index lists its channels: none of ours (mcap skips it too)
            data = _chunk_records(f, ci.chunk_start_offset, ci.chunk_length)
            at, end = 0, len(data)
            while at < end:
                op, length = _RECORD_HEAD.unpack_from(data, at)
                body = at + _RECORD_HEAD.size
                at = body + length
                if at > end:
                    raise _Unexpected("record past its chunk")
                if op != _MESSAGE_OP:
                    continue  # schemas and channels: the summary has them all
                cid, seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
                channel = wanted.get(cid)
                if channel is None:
                    continue
                msg = Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=publish_time,
                              data=data[body + _MESSAGE_HEAD.size:at])
                col.message(schemas.get(channel.schema_id), channel, msg)
        for record in reader.iter_metadata():
            col.meta(record)
    return col.result(complete=True)


def read_report_log(path: Path) -> RunLog:
    """The report's topics of a run log, and every metadata record: the frames ``read_run(path,
    topics=REPORT_TOPICS)`` gives, by a scan that decodes only those topics' records."""
    try:
        return _read_wanted(Path(path), REPORT_TOPICS)
    except Exception:  # noqa: BLE001 - anything unexpected: the library's reader, which recovers cut files
        return read_run(path, topics=REPORT_TOPICS)
