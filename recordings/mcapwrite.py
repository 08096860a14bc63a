"""A chunked, indexed MCAP writer whose per-message cost is one ``struct.pack``.

It writes the layout ``mcap.writer.Writer`` writes (MCAP spec v0: header; schemas and
channels inside the chunk in progress; zstd chunks each followed by its message indexes;
metadata and attachments between chunks; data end; a summary repeating schemas and
channels, with statistics, chunk, attachment and metadata indexes and summary offsets;
footer), read by the ``mcap`` library's seeking and streaming readers alike. The records
other than messages and message indexes are the library's own record classes; a message
record is packed in one call, and a chunk's message indexes are packed per channel when
the chunk is finished (the library's writer builds both field by field, ~6 us a message,
which an hour-long run of 2 M messages pays for in tens of seconds).
"""

from __future__ import annotations

import struct
import zlib
from array import array
from bisect import bisect_right
from itertools import accumulate, chain, repeat
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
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
# opcode, record length, channel id, sequence, log time, publish time (then the payload)
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = _MESSAGE_HEAD.size - 9  # the record's length without its payload
_SEQUENCE_AT = 11  # offset of the sequence in a message record (log and publish time after it)
_TIMES = struct.Struct("<QQ")
# opcode, record length, channel id, byte length of the (log time, offset) pairs
_INDEX_HEAD = struct.Struct("<BQHI")
# a chunk index: message start and end time, chunk start offset and length, byte length of
# the (channel id, message index offset) entries; after them: message index length,
# compression (a length-prefixed string), compressed and uncompressed size
_OFFSET_ENTRY = struct.Struct("<HQ")
_BULK_FROM = 16  # messages of one call from which add_messages packs them in bulk
_CHUNK_INDEX_TIMES = struct.Struct("<QQQQI")
_CHUNK_INDEX_SIZES = struct.Struct("<QI4sQQ")


class _Packed:
    """A record already packed, written into the summary as the library's records are."""

    def __init__(self, data: bytes):
        self.data = data

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.data)


class ChunkedWriter:
    """The subset of ``mcap.writer.Writer`` a recording uses, with the same file layout."""

    def __init__(self, stream: BinaryIO, chunk_size: int, compression_level: int = 3):
        self._out = stream
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=compression_level)
        self._pos = 0  # bytes written to the stream
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[_Packed] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._counts: dict[int, int] = {}
        self._n_messages = self._n_metadata = self._n_attachments = self._n_chunks = 0
        self._start = self._end = 0  # of every message's log time
        self._new_chunk()

    # the chunk in progress: records as a list of byte strings, and per channel the
    # (log time, offset in the chunk) pairs of its messages
    def _new_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._size = 0
        self._cids = array("H")  # each message's channel, in order
        self._pairs = array("Q")  # and its (log time, offset in the chunk)
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0

    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)

    def _record(self, record) -> bytes:
        b = RecordBuilder()
        record.write(b)
        return b.end()

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC)
        self._write(self._record(Header(profile, library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        self._schemas[sid] = schema = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._add_to_chunk(self._record(schema))
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        cid = len(self._channels) + 1
        self._channels[cid] = ch = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                           schema_id=schema_id, metadata=dict(metadata or {}))
        self._counts[cid] = 0
        self._add_to_chunk(self._record(ch))
        return cid

    def _add_to_chunk(self, rec: bytes) -> None:
        self._parts.append(rec)
        self._size += len(rec)
        if self._size > self._chunk_size:
            self._finish_chunk()

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """One message record into the chunk in progress (the hot path of a recorder)."""
        self._parts.append(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data),
                                              channel_id, sequence, log_time, publish_time))
        self._parts.append(data)
        self._cids.append(channel_id)
        self._pairs.append(log_time)
        self._pairs.append(self._size)
        self._size += _MESSAGE_HEAD.size + len(data)
        self._booked(1, log_time)

    def add_messages(self, channel_ids, log_time: int, datas, sequences,
                     publish_time: int | None = None) -> None:
        """Message records of one log (and publish) time into the chunk in progress, in
        order; a new chunk is begun after the message that fills one."""
        published = log_time if publish_time is None else publish_time
        if len(datas) < _BULK_FROM:  # a few: one at a time costs less than the set-up below
            for cid, data, seq in zip(channel_ids, datas, sequences, strict=True):
                self.add_message(cid, log_time, data, published, seq)
            return
        sizes = [_MESSAGE_HEAD.size + len(data) for data in datas]
        ends = list(accumulate(sizes))
        done, n = 0, len(sizes)
        while done < n:  # the messages up to the one that fills the chunk (or all), at once
            before = ends[done - 1] if done else 0
            last = min(bisect_right(ends, before + self._chunk_size - self._size, done), n - 1)
            self._add_run(channel_ids[done:last + 1], log_time, datas[done:last + 1],
                          sequences[done:last + 1], published, sizes[done:last + 1])
            done = last + 1

    def add_records(self, rows: MessageRows, records: np.ndarray, log_time: int) -> None:
        """Message records packed by ``rows`` (``MessageRows.pack``) at ``log_time``, in order;
        a new chunk is begun after the message that fills one, as ``add_messages`` does."""
        starts, n, done = rows.starts, len(rows.channel_ids), 0
        while done < n:
            # the first message whose end passes the chunk's room (or the last), and all
            # before it, at once
            room = self._chunk_size - self._size + starts[done]
            last = min(int(np.searchsorted(starts[done + 1:], room, side="right")) + done, n - 1)
            begin, end = int(starts[done]), int(starts[last + 1])
            self._parts.append(records[begin:end].tobytes())
            self._cids.frombytes(rows.channel_ids[done:last + 1].tobytes())
            pairs = np.empty((last + 1 - done, 2), np.uint64)
            pairs[:, 0] = log_time
            pairs[:, 1] = starts[done:last + 1] - begin + self._size
            self._pairs.frombytes(pairs.tobytes())
            self._size += end - begin
            self._booked(last + 1 - done, log_time)
            done = last + 1

    def _add_run(self, channel_ids, log_time: int, datas, sequences, published: int,
                 sizes: list[int]) -> None:
        """Messages of which only the last may fill the chunk: heads packed and offsets summed
        in bulk, each message's channel and (log time, offset) kept for the chunk's index."""
        head, fixed, opcode = _MESSAGE_HEAD.pack, _MESSAGE_FIXED, Opcode.MESSAGE
        self._parts.extend(chain.from_iterable(zip(
            [head(opcode, fixed + len(data), cid, seq, log_time, published)
             for cid, data, seq in zip(channel_ids, datas, sequences, strict=True)], datas,
            strict=True)))
        self._cids.extend(channel_ids)  # grouped by channel when the chunk is finished
        self._pairs.extend(chain.from_iterable(zip(
            repeat(log_time, len(sizes)), accumulate(sizes[:-1], initial=self._size),
            strict=True)))
        self._size += sum(sizes)
        self._booked(len(sizes), log_time)

    def _booked(self, n: int, log_time: int) -> None:
        """n messages of ``log_time`` are in the chunk: its time range, and its end once full."""
        if self._chunk_messages == 0:
            self._chunk_start = self._chunk_end = log_time
        else:
            self._chunk_start = min(self._chunk_start, log_time)
            self._chunk_end = max(self._chunk_end, log_time)
        self._chunk_messages += n
        if self._size > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Compress and write the chunk in progress and its message indexes (a chunk without
        messages is kept: its schema and channel records go out with the next one)."""
        if self._chunk_messages == 0:
            return
        data = b"".join(self._parts)
        packed = self._zstd.compress(data)
        chunk = Chunk(compression="zstd", data=packed, message_start_time=self._chunk_start,
                      message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(data),
                      uncompressed_size=len(data))
        rec = self._record(chunk)
        start = self._pos
        self._write(rec)
        index_start = self._pos
        offsets = []  # the chunk index's (channel, offset of its message index) entries
        pieces = []
        at = index_start
        counts = self._counts
        index_head, entry, opcode = _INDEX_HEAD.pack, _OFFSET_ENTRY.pack, Opcode.MESSAGE_INDEX
        # the messages' (log time, offset) pairs grouped by channel (in message order within
        # one), the channels in the order they first appear in the chunk
        cids = np.frombuffer(self._cids, np.uint16)
        by_channel = np.argsort(cids, kind="stable")
        grouped = np.frombuffer(self._pairs, np.uint64).reshape(-1, 2)[by_channel]
        channels, first, n_of = np.unique(cids, return_index=True, return_counts=True)
        ends = np.cumsum(n_of)
        for i in np.argsort(first).tolist():  # message index: channel, byte length, pairs
            cid, n = int(channels[i]), int(n_of[i])
            counts[cid] += n
            piece = (index_head(opcode, 6 + 16 * n, cid, 16 * n)
                     + grouped[ends[i] - n:ends[i]].tobytes())
            offsets.append(entry(cid, at))
            at += len(piece)
            pieces.append(piece)
        self._write(b"".join(pieces))
        # the chunk index packed here (the library's ChunkIndex record, field by field, cost
        # ~1 us an entry: a chunk of a 2000-bus run has an entry for each of ~1200 channels)
        body = b"".join([_CHUNK_INDEX_TIMES.pack(self._chunk_start, self._chunk_end, start,
                                                 len(rec), 10 * len(offsets)),
                         *offsets, _CHUNK_INDEX_SIZES.pack(at - index_start, 4, b"zstd",
                                                           len(packed), len(data))])
        self._chunk_indexes.append(_Packed(struct.pack("<BQ", Opcode.CHUNK_INDEX, len(body))
                                           + body))
        if self._n_messages == 0:
            self._start, self._end = self._chunk_start, self._chunk_end
        else:
            self._start, self._end = min(self._start, self._chunk_start), max(self._end,
                                                                               self._chunk_end)
        self._n_messages += self._chunk_messages
        self._n_chunks += 1
        self._new_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(rec), name=name))
        self._write(rec)
        self._n_metadata += 1

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        rec = self._record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                      media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._pos, length=len(rec), log_time=log_time, create_time=create_time,
            data_size=len(data), name=name, media_type=media_type))
        self._write(rec)
        self._n_attachments += 1

    def flush(self) -> None:
        """Finish the chunk in progress (if it has messages) and flush the stream."""
        self._finish_chunk()
        self._out.flush()

    def finish(self) -> None:
        """The last chunk, data end, summary section and footer (the stream stays open)."""
        self._finish_chunk()
        self._write(self._record(DataEnd(0)))
        summary_start = self._pos
        groups: list[tuple[int, list]] = [
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(self._channels.values())),
            (Opcode.STATISTICS, [Statistics(
                message_count=self._n_messages, schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=self._n_attachments,
                metadata_count=self._n_metadata, chunk_count=self._n_chunks,
                message_start_time=self._start, message_end_time=self._end,
                channel_message_counts={c: n for c, n in self._counts.items() if n})]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes)]
        summary = RecordBuilder()
        offsets = []
        for opcode, records in groups:
            begin = summary.count
            for r in records:
                r.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=summary.count - begin))
        offset_start = summary_start + summary.count
        for o in offsets:
            o.write(summary)
        data = summary.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start),
                         zlib.crc32(data))
        self._write(data)
        self._write(self._record(Footer(summary_start=summary_start,
                                        summary_offset_start=offset_start, summary_crc=crc)))
        self._write(MAGIC)


class MessageRows:
    """The message records of batches that repeat one layout (wire.protocol.BatchForm on
    fixed channels), packed by numpy from a template: each record's opcode, length,
    channel and payload prefix are the template's; a batch fills in every record's
    sequence, log and publish time and its payload's row (``pack``)."""

    def __init__(self, channel_ids: list[int], prefixes: tuple[bytes, ...], width: int):
        heads = [_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(p) + width, cid, 0, 0,
                                    0) + p for cid, p in zip(channel_ids, prefixes, strict=True)]
        self.channel_ids = np.asarray(channel_ids, np.uint16)
        self.starts = np.zeros(len(heads) + 1, np.int64)  # each record's offset, then the end
        np.cumsum([len(h) + width for h in heads], out=self.starts[1:])
        self._template = np.frombuffer(b"".join(h + bytes(width) for h in heads), np.uint8)
        at = self.starts[:-1, None]
        # the sequence (uint32), log and publish time (uint64 each) of every head
        self._times = at + _SEQUENCE_AT + np.arange(20)
        self._rows = (at + np.array([len(h) for h in heads])[:, None]) + np.arange(width)

    def pack(self, sequences: list[int], log_time: int, published: int, rows: np.ndarray
             ) -> np.ndarray:
        """The records (uint8) of one batch: ``rows`` are their payloads' rows."""
        out = self._template.copy()
        n = len(sequences)
        times = np.empty((n, 20), np.uint8)
        times[:, :4] = np.asarray(sequences, "<u4").view(np.uint8).reshape(n, 4)
        times[:, 4:] = np.frombuffer(_TIMES.pack(log_time, published), np.uint8)
        out[self._times] = times
        out[self._rows] = rows
        return out
