"""Reading a recording's messages by scanning its records gives exactly what the mcap
library's reader gives: real MCAP files written by our writer and by the library's own
(zstd, lz4, uncompressed, unchunked), and a clear error for a damaged one."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from recordings.errors import RecordingError
from recordings.mcapio import McapSink, iter_messages
from wire.protocol import Keys, Message, encode


def _library(path: Path) -> list[tuple[str, bytes, int, int, int]]:
    with open(path, "rb") as fh:
        return [(c.topic, m.data, m.log_time, m.publish_time, m.sequence)
                for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]


def _ours(path: Path, n: int) -> None:
    """n messages on 40 channels, several 1 MB chunks (the recorder's writer)."""
    keys = Keys("scan")
    sink = McapSink(path)
    for i in range(n):
        data = encode(Message("u", f"gen/G{i % 40}", i // 40, i // 40, 0.02 * (i // 40), 0.04,
                              {"u": 1e-4 * i}))
        sink.write(keys.u(f"G{i % 40}"), data, 10**9 + 1000 * i, 10**9 + 999 * i, i // 40)
    sink.close()


def _libraries(path: Path, compression: CompressionType, chunked: bool, n: int) -> None:
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=64 * 1024, compression=compression, use_chunking=chunked)
        w.start(profile="eagc", library="test")
        schema = w.register_schema("eagc.u", "jsonschema", b"{}")
        channels = [w.register_channel(f"eagc/x/gen/G{c}/u", "msgpack", schema)
                    for c in range(7)]
        for i in range(n):
            w.add_message(channels[i % 7], log_time=5 + i, data=bytes([i % 251]) * (i % 90),
                          publish_time=3 + i, sequence=i)
        w.finish()


def test_our_recordings_scan_as_the_library_reads_them(tmp_path):
    path = tmp_path / "ours.mcap"
    _ours(path, 30_000)  # about 3 MB: several chunks
    got = list(iter_messages(path))
    assert len(got) == 30_000
    assert got == _library(path)


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE])
@pytest.mark.parametrize("chunked", [True, False])
def test_the_librarys_files_scan_as_it_reads_them(tmp_path, compression, chunked):
    path = tmp_path / "lib.mcap"
    _libraries(path, compression, chunked, 5_000)
    got = list(iter_messages(path))
    assert len(got) == 5_000
    assert got == _library(path)


def test_a_damaged_file_is_one_clear_error(tmp_path):
    path = tmp_path / "ours.mcap"
    _ours(path, 30_000)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])  # ends inside a chunk
    with pytest.raises(RecordingError, match="truncated or corrupt"):
        list(iter_messages(cut))
    lib = tmp_path / "lib.mcap"
    _libraries(lib, CompressionType.NONE, True, 5_000)  # chunks with their CRC
    raw = bytearray(lib.read_bytes())
    at = raw.index(bytes([7 % 251]) * 7)  # a message's payload inside the first chunk
    raw[at] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    with pytest.raises(RecordingError, match="CRC"):
        list(iter_messages(bad))
