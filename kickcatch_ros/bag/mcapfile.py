"""MCAP files for bags: a crash-safe sink for writing and a tolerant scanner for reading.

Writing goes through :class:`DirectSink`: every record the ``mcap`` writer
emits (one whole chunk, then its message indexes) goes straight to the
operating system, so when the process is killed every chunk written so far is
in the file and at most the chunk being built is lost.

Reading walks the file record by record (MCAP records are framed as opcode,
uint64 length, body) with the ``mcap`` library's record classes. It does not
need the summary section at the end, so it reads files whose writer was
killed, and it reports what is wrong instead of stopping at the first error:
a truncated record, a chunk whose CRC does not match (the chunk is skipped,
the framing still holds), a missing footer.
"""
from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, Header, Message, Metadata, Schema,
                          Statistics)
from mcap.stream_reader import CRCValidationError, breakup_chunk

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_OPNAMES = {op.value: op.name.title().replace("_", "") for op in Opcode}


class DirectSink:
    """Unbuffered binary output file with ``write``/``tell``/``flush``/``close``.

    Not an ``io.RawIOBase``, so the ``mcap`` writer does not wrap it in a buffer.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view.nbytes:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass  # nothing is buffered in this process

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class FileScan:
    """What one MCAP file holds, as far as it can be read.

    ``messages`` holds ``(channel_id, log_time_ns, publish_time_ns, data)``
    in file order when the scan kept them; ``counts`` is per channel id.
    ``closed`` means the file ends with a footer and the closing magic.
    """

    path: Path
    size: int = 0
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    messages: list[tuple[int, int, int, bytes]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunks: int = 0
    bad_chunks: int = 0
    readable_bytes: int = 0      # end of the last complete record
    closed: bool = False
    problems: list[str] = field(default_factory=list)
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    @property
    def ok(self) -> bool:
        return self.closed and not self.problems

    def describe(self) -> str:
        """One line: what is wrong with the file, or 'ok'."""
        if self.ok:
            return "ok"
        return "; ".join(self.problems)


def _opname(op: int) -> str:
    return _OPNAMES.get(op, f"unknown(0x{op:02x})")


def scan(path: Path, keep: bool = False) -> FileScan:
    """Read every complete record of ``path``; note each problem on the way.

    With ``keep`` the messages themselves are collected (file order). The file is
    read into memory whole: splits are bounded (max_bag_size / max_bag_duration).
    """
    path = Path(path)
    res = FileScan(path=path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        res.problems.append(f"cannot read: {exc.strerror or exc}")
        return res
    res.size = len(data)
    if data[:8] != MAGIC:
        res.problems.append("not an MCAP file (no MCAP magic at byte 0)"
                            if len(data) >= 8 else f"only {len(data)} bytes: no MCAP header")
        return res
    pos = 8
    res.readable_bytes = 8
    while True:
        left = len(data) - pos
        if left == 0:
            res.problems.append(
                f"ends at byte {pos} after {res.chunks} chunks without a footer "
                "(not closed: the writer was stopped or killed)")
            break
        if left < 9:
            res.problems.append(f"truncated at byte {len(data)}: {left} stray bytes after the "
                                f"last complete record (byte {pos})")
            break
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0 or op >= 0x80:
            res.problems.append(f"corrupt at byte {pos}: invalid record opcode 0x{op:02x}; "
                                "the rest of the file cannot be framed")
            break
        body_end = pos + 9 + length
        if body_end > len(data):
            res.problems.append(
                f"truncated at byte {len(data)}: the {_opname(op)} record at byte {pos} needs "
                f"{length} bytes, only {left - 9} present (file cut short, e.g. a crash)")
            break
        body = data[pos + 9:body_end]
        if op == Opcode.FOOTER:
            res.readable_bytes = body_end
            if data[body_end:body_end + 8] != MAGIC:
                res.problems.append(f"no closing MCAP magic after the footer (byte {body_end})")
            else:
                res.closed = True
            break
        _record(res, op, body, pos, keep)
        res.readable_bytes = body_end
        pos = body_end
    return res


def _record(res: FileScan, op: int, body: bytes, pos: int, keep: bool) -> None:
    """Interpret one top-level record (chunks are opened and checked)."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        if op == Opcode.HEADER:
            res.header = Header.read(stream)
        elif op == Opcode.SCHEMA:
            _add(res, Schema.read(stream), keep)
        elif op == Opcode.CHANNEL:
            _add(res, Channel.read(stream), keep)
        elif op == Opcode.MESSAGE:
            _add(res, Message.read(stream, len(body)), keep)
        elif op == Opcode.CHUNK:
            _chunk(res, Chunk.read(stream), pos, keep)
        elif op == Opcode.METADATA:
            md = Metadata.read(stream)
            res.metadata[md.name] = dict(md.metadata)
        elif op == Opcode.STATISTICS:
            res.statistics = Statistics.read(stream)
    except (McapError, ValueError, struct.error, UnicodeDecodeError, KeyError) as exc:
        res.problems.append(f"corrupt {_opname(op)} record at byte {pos}: {exc}")


def _chunk(res: FileScan, chunk: Chunk, pos: int, keep: bool) -> None:
    try:
        records = breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError:
        res.bad_chunks += 1
        res.problems.append(f"chunk at byte {pos} is corrupt (CRC mismatch): skipped")
        return
    except Exception as exc:  # noqa: BLE001 - decompressors raise their own types
        res.bad_chunks += 1
        res.problems.append(f"chunk at byte {pos} cannot be decompressed ({chunk.compression}: "
                            f"{exc}): skipped")
        return
    res.chunks += 1
    for rec in records:
        _add(res, rec, keep)


def _add(res: FileScan, rec, keep: bool) -> None:
    if isinstance(rec, Schema):
        res.schemas[rec.id] = rec
    elif isinstance(rec, Channel):
        res.channels[rec.id] = rec
    elif isinstance(rec, Message):
        cid = rec.channel_id
        res.counts[cid] = res.counts.get(cid, 0) + 1
        t = rec.log_time
        res.start_ns = t if res.start_ns is None else min(res.start_ns, t)
        res.end_ns = t if res.end_ns is None else max(res.end_ns, t)
        if keep:
            res.messages.append((cid, t, rec.publish_time, rec.data))
