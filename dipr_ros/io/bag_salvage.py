"""Salvage of damaged rosbag2 storage files: a .db3 read row by row, an .mcap scanned record by
record with a jump to the next intact chunk. Each yields (topic, type, timestamp ns, bytes) and
appends what it could not read to a `problems` list."""

from __future__ import annotations

import os
import sqlite3
import struct
import zlib
from pathlib import Path
from typing import Iterator


def salvage_sqlite(
    path: Path, problems: list, topic_names: dict | None = None, expected: int = 0
) -> tuple[dict, Iterator | None]:
    """(topics by id {id: (name, type)}, message iterator) from a damaged .db3, row by row.

    A truncated file is opened with writable_schema (SQLite then accepts a file shorter than its
    header says); rows are probed by id up to max(id) or, when the index is unreadable, up to
    `expected` and then until 256 ids in a row fail."""
    try:
        conn = sqlite3.connect(f"file:{path}?immutable=1&mode=ro", uri=True)
        conn.execute("PRAGMA writable_schema=ON")
    except sqlite3.Error as exc:
        problems.append(f"{path.name}: cannot open as SQLite: {exc}")
        return {}, None
    topics: dict = {}
    try:
        for tid, name, typ in conn.execute("SELECT id, name, type FROM topics"):
            topics[int(tid)] = (str(name), str(typ))
    except sqlite3.Error as exc:
        problems.append(
            f"{path.name}: topics table unreadable ({exc}): not a rosbag2 sqlite3 "
            f"file, or its first pages are damaged"
        )
        if topic_names:
            topics = dict(topic_names)
    try:
        (max_id,) = conn.execute("SELECT max(id) FROM messages").fetchone()
        max_id = int(max_id or 0)
    except sqlite3.Error:
        max_id = -1

    def rows():
        bad, i, fails = [], 1, 0
        try:
            while True:
                if max_id >= 0 and i > max_id:
                    break
                if max_id < 0 and i > expected and fails >= 256:
                    break
                try:
                    row = conn.execute(
                        "SELECT topic_id, timestamp, data FROM messages WHERE id=?", (i,)
                    ).fetchone()
                except sqlite3.Error:
                    row = False
                if row is None:  # a gap (deleted row), not damage
                    fails += 1
                elif row is False or int(row[0]) not in topics or row[2] is None:
                    bad.append(i)
                    fails += 1
                else:
                    fails = 0
                    tid, ts, data = row
                    yield topics[int(tid)][0], topics[int(tid)][1], int(ts), bytes(data)
                i += 1
        finally:
            conn.close()
            bad = [b for b in bad if max_id >= 0 or b <= max(expected, 0) or b < i - fails]
            if bad:
                problems.append(
                    f"{path.name}: {len(bad)} message row(s) unreadable "
                    f"(ids {_ranges(bad)}): the file is corrupt or truncated"
                )

    return topics, rows()


def _ranges(ids: list) -> str:
    out, start, prev = [], None, None
    for i in ids:
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            out.append(f"{start}-{prev}" if prev != start else str(start))
            start = prev = i
    if start is not None:
        out.append(f"{start}-{prev}" if prev != start else str(start))
    return ", ".join(out)


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _plausible_chunk(buf: bytes, pos: int, end: int) -> bool:
    """Does a chunk record (opcode 0x06) start at pos?"""
    if pos + 9 + 40 > end or buf[pos] != 0x06:
        return False
    (length,) = struct.unpack_from("<Q", buf, pos + 1)
    if length < 40 or pos + 9 + length > end:
        return False
    t0, t1, _usize, _crc, clen = struct.unpack_from("<QQQII", buf, pos + 9)
    if t0 > t1 or clen > 8 or pos + 9 + 32 + clen + 8 > end:
        return False
    comp = bytes(buf[pos + 9 + 32 : pos + 9 + 32 + clen])
    if comp not in (b"", b"zstd", b"lz4"):
        return False
    (csize,) = struct.unpack_from("<Q", buf, pos + 9 + 32 + clen)
    return 32 + clen + 8 + csize == length


def _chunk_header_ok(buf: bytes, pos: int, end: int) -> bool:
    """Is there an uncompressed chunk header at pos (the records may be cut off)?"""
    if pos + 9 + 40 > end:
        return False
    t0, t1, _usize, _crc, clen = struct.unpack_from("<QQQII", buf, pos + 9)
    return t0 <= t1 and clen == 0


def _mcap_records(buf: bytes, start: int, end: int, where: str, problems: list, resync: bool = False):
    """(opcode, content offset, length) of the records in buf[start:end]. A record that does not
    fit (truncation or garbage) is reported in `problems`; with resync the scan goes on at the
    next plausible chunk record, else it stops."""
    pos = start
    while pos < end:
        op = buf[pos]
        length = struct.unpack_from("<Q", buf, pos + 1)[0] if pos + 9 <= end else None
        if (
            resync
            and length is not None
            and op == 0x06
            and pos + 9 + length > end
            and _chunk_header_ok(buf, pos, end)
        ):
            problems.append(
                f"{where}: the chunk at byte {pos} is cut off after {end - pos - 9} "
                f"of {length} bytes: the file is truncated; reading what is there"
            )
            yield op, pos + 9, end - pos - 9
            return
        if length is None or op == 0 or pos + 9 + length > end:
            what = (
                f"truncated record header at byte {pos}"
                if length is None
                else f"record at byte {pos} (opcode 0x{op:02x}, length {length}) runs past the "
                f"end of the data ({end} bytes)"
            )
            nxt = -1
            if resync:
                nxt = buf.find(b"\x06", pos + 1, end)
                while nxt >= 0 and not _plausible_chunk(buf, nxt, end):
                    nxt = buf.find(b"\x06", nxt + 1, end)
            if nxt < 0:
                problems.append(
                    f"{where}: {what}: the file is truncated or corrupt; the rest "
                    f"({end - pos} bytes) is unreadable"
                )
                return
            problems.append(
                f"{where}: {what}: corrupt data; skipped {nxt - pos} bytes to the next chunk at byte {nxt}"
            )
            pos = nxt
            continue
        yield op, pos + 9, length
        pos += 9 + length


def _mcap_string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode("utf-8"), pos + 4 + n


def salvage_mcap(path: Path, problems: list) -> tuple[dict, Iterator | None]:
    """(channels {id: (topic, type)}, message iterator) from a damaged .mcap: a linear scan of its
    records (a first pass collects the schemas and channels, wherever they are); unreadable
    records and chunks are skipped and reported."""
    import mmap

    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    except (OSError, ValueError) as exc:
        problems.append(f"{path.name}: cannot read: {exc}")
        return {}, None
    if buf[: len(_MCAP_MAGIC)] != _MCAP_MAGIC:
        problems.append(f"{path.name}: not an MCAP file (bad magic bytes at the start)")
        return {}, None
    schemas: dict = {}
    channels: dict = {}

    def parse(data, start: int, end: int, where: str, report: list, messages: bool):
        for op, off, length in _mcap_records(data, start, end, where, report, resync=data is buf):
            try:
                if op == 0x03:  # schema
                    (sid,) = struct.unpack_from("<H", data, off)
                    name, _ = _mcap_string(data, off + 2)
                    schemas[sid] = name
                elif op == 0x04:  # channel
                    cid, sid = struct.unpack_from("<HH", data, off)
                    topic, _ = _mcap_string(data, off + 4)
                    channels[cid] = (topic, schemas.get(sid, channels.get(cid, ("", ""))[1]))
                elif op == 0x05 and messages:  # message
                    cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", data, off)
                    if cid in channels:
                        yield (
                            channels[cid][0],
                            channels[cid][1],
                            int(log_time),
                            bytes(data[off + 22 : off + length]),
                        )
                elif op == 0x06 and data is buf:  # chunk
                    _t0, _t1, usize, crc = struct.unpack_from("<QQQI", data, off)
                    comp, p = _mcap_string(data, off + 28)
                    (csize,) = struct.unpack_from("<Q", data, p)
                    cut = p + 8 + csize > off + length
                    if cut and comp:
                        raise ValueError("compressed chunk data exceeds the chunk record")
                    raw = bytes(data[p + 8 : min(p + 8 + csize, off + length)])
                    if cut:  # uncompressed and truncated: parse the records that are complete
                        yield from parse(
                            raw, 0, len(raw), f"{where}: cut-off chunk at byte {off - 9}", report, messages
                        )
                        continue
                    if comp:
                        from rosbags.rosbag2.storage_mcap import decompress

                        inner = decompress(raw, comp, usize, crc)
                    else:
                        inner = raw
                        if len(inner) != usize:
                            raise ValueError(f"chunk size {len(inner)} != {usize}")
                        if crc and zlib.crc32(inner) != crc:
                            raise ValueError("chunk checksum mismatch")
                    yield from parse(
                        inner, 0, len(inner), f"{where}: chunk at byte {off - 9}", report, messages
                    )
                elif op == 0x02:  # footer
                    return
            except Exception as exc:  # a garbage record, whatever the parser says
                report.append(
                    f"{where}: record at byte {off - 9} (opcode 0x{op:02x}) is "
                    f"corrupt ({type(exc).__name__}: {exc}); skipped"
                )

    for _ in parse(buf, len(_MCAP_MAGIC), len(buf), path.name, [], False):
        pass  # first pass: schemas and channels only

    def messages():
        try:
            yield from parse(buf, len(_MCAP_MAGIC), len(buf), path.name, problems, True)
        finally:
            if isinstance(buf, mmap.mmap):
                buf.close()

    return dict(channels), messages()


def mcap_channels(path: Path) -> dict:
    """The channels of a damaged .mcap."""
    channels, it = salvage_mcap(path, [])
    if it is not None:
        it.close()
    return channels


def sqlite_topics(path: Path) -> dict:
    """The topics of a damaged .db3."""
    topics, it = salvage_sqlite(path, [])
    if it is not None:
        it.close()
    return topics
