"""A recording written by a process of its own: the MCAP file and the run's summary on the
second core while the caller computes.

``WriterProcess`` has ``McapSink``'s writing methods (``write``, ``metadata``, ``attach``,
``close``, and ``write_message`` for a message of the caller's own, which the writer
encodes). The caller's side only appends each message to a batch (columns of key numbers,
time stamps, sequence numbers and sizes, and the payloads; or the message's fields) and
hands a batch to the writer
every ``BATCH_MESSAGES`` messages over a pipe (the stdin of a fresh interpreter); the
writer writes every message to the MCAP file (``recordings.mcapio.McapSink``) and feeds its
decoded payload, in recorded order, to the ``RunSummarizer`` it was given, which comes
back whole from ``close``. The
file and the summary are those ``McapSink`` and the summarizer would make in the caller's
process. A writer that fails makes the caller's next call raise RecordingError naming
why; what it wrote before stays a readable (recoverable) file.
"""

from __future__ import annotations

import pickle
import signal
import struct
import subprocess
import sys
from array import array
from pathlib import Path
from typing import Any

from recordings.errors import RecordingError
from wire.protocol import Message
from wire.supervision import die_with_supervisor, supervising

BATCH_MESSAGES = 2048  # messages framed before a batch goes to the writer


class WriterProcess:
    """The caller's side of a recording written by another process (see the module)."""

    def __init__(self, path: Path, library: str, summarizer: Any | None = None):
        # a fresh interpreter (not multiprocessing's spawn, which re-runs a caller's script)
        with supervising():  # it dies with this process (wire.supervision)
            self._proc = subprocess.Popen([sys.executable, "-m", "recordings.writer"],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE)
        self._keys: dict[str, int] = {}
        self._new_keys: list[str] = []
        self._columns = _Columns()
        self._messages: list[tuple] = []  # (key, message fields, log ns), encoded there
        self._closed = False
        self._frame(_CALL, pickle.dumps((str(path), library, summarizer)))

    def write(self, key: str, data: bytes, recv_ns: int, sent_ns: int, seq: int) -> None:
        if self._messages:  # the file keeps the order of the calls
            self._send()
        n = self._keys.get(key)
        if n is None:
            n = self._keys[key] = len(self._keys)
            self._new_keys.append(key)
        c = self._columns
        c.key.append(n)
        c.log.append(recv_ns)
        c.publish.append(sent_ns or recv_ns)
        c.seq.append(seq)
        c.size.append(len(data))
        c.data.append(data)
        if len(c.data) >= BATCH_MESSAGES:
            self._send()

    def write_message(self, key: str, msg: Message, log_ns: int) -> None:
        """A message of the caller's own, encoded by the writer (``wire.protocol.encode``,
        publish time = log time): the caller only appends it to a list."""
        if self._columns.data:  # the file keeps the order of the calls
            self._send()
        self._messages.append((key, tuple(msg), log_ns))
        if len(self._messages) >= BATCH_MESSAGES:
            self._send()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._send()
        self._frame(_CALL, pickle.dumps(("metadata", (name, dict(data)))))

    def attach(self, name: str, data: bytes, when_ns: int,
               media_type: str = "application/toml") -> None:
        self._send()
        self._frame(_CALL, pickle.dumps(("attach", (name, data, when_ns, media_type))))

    def _send(self) -> None:
        """The framed messages as one batch: the keys first seen, then each column; the
        caller's own messages as one pickled list."""
        if self._messages:
            self._frame(_OWN, pickle.dumps(self._messages, protocol=pickle.HIGHEST_PROTOCOL))
            self._messages = []
        c = self._columns
        if not c.data and not self._new_keys:
            return
        keys = "\n".join(self._new_keys).encode()
        head = _BATCH_HEAD.pack(len(c.data), len(self._new_keys), len(keys))
        self._frame(_MESSAGES, b"".join([head, keys, c.key.tobytes(), c.log.tobytes(),
                                         c.publish.tobytes(), c.seq.tobytes(),
                                         c.size.tobytes(), *c.data]))
        self._new_keys = []
        self._columns = _Columns()

    def _frame(self, kind: int, data: bytes) -> None:
        """One length-prefixed frame to the writer (kind _END: the end)."""
        try:
            self._proc.stdin.write(_FRAME_HEAD.pack(kind, len(data)))  # type: ignore[union-attr]
            self._proc.stdin.write(data)  # type: ignore[union-attr]
        except (BrokenPipeError, ValueError):
            raise RecordingError(f"the recording writer stopped: {self._failure()}") from None

    def _failure(self) -> str:
        self._proc.kill()
        _, err = self._proc.communicate()
        last = err.decode(errors="replace").strip().splitlines()
        return last[-1] if last else f"exit code {self._proc.returncode}"

    def close(self) -> Any | None:
        """Write what is framed, finish the file; returns the summarizer fed in the writer."""
        if self._closed:
            return None
        self._closed = True
        self._send()
        self._frame(_END, b"")
        try:
            out, err = self._proc.communicate(timeout=600)
        except subprocess.TimeoutExpired:  # never leave an orphan
            self._proc.kill()
            self._proc.communicate()
            raise RecordingError("the recording writer did not finish its file") from None
        if self._proc.returncode != 0 or not out:
            last = err.decode(errors="replace").strip().splitlines()
            raise RecordingError("the recording writer failed: "
                                 + (last[-1] if last else f"exit code {self._proc.returncode}"))
        return pickle.loads(out)


class _Columns:
    """A batch in the making: per message its key number, log and publish time (ns),
    sequence number, payload size, and the payloads."""

    def __init__(self) -> None:
        self.key, self.size = array("I"), array("I")
        self.log, self.publish, self.seq = array("q"), array("q"), array("q")
        self.data: list[bytes] = []


_MESSAGES, _CALL, _OWN, _END = 1, 2, 3, 0  # frame kinds
_FRAME_HEAD = struct.Struct("<BQ")  # kind, bytes
_BATCH_HEAD = struct.Struct("<III")  # messages, new keys, bytes of the new keys


def _read_frame(stream) -> tuple[int, bytes]:
    head = stream.read(_FRAME_HEAD.size)
    if len(head) < _FRAME_HEAD.size:
        raise EOFError("the caller went away")
    kind, size = _FRAME_HEAD.unpack(head)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError("the caller went away")
    return kind, data


def _unbatch(data: bytes, keys: list[str]):
    """(key, payload, log ns, publish ns, seq) of each message of a batch; the keys first
    seen in it are appended to ``keys``."""
    n, n_new, key_bytes = _BATCH_HEAD.unpack_from(data, 0)
    at = _BATCH_HEAD.size
    if n_new:
        keys.extend(data[at:at + key_bytes].decode().split("\n"))
    at += key_bytes
    cols = []
    for code in ("I", "q", "q", "q", "I"):
        col = array(code)
        col.frombytes(data[at:at + n * col.itemsize])
        at += n * col.itemsize
        cols.append(col)
    key, log, publish, seq, size = cols
    view = memoryview(data)
    for i in range(n):
        end = at + size[i]
        yield keys[key[i]], bytes(view[at:end]), log[i], publish[i], seq[i]
        at = end


def serve() -> None:
    """The writer: unframe each batch into the MCAP file and the summarizer until the end,
    finish the file, print the fed summarizer (pickled) on stdout."""
    from recordings.mcapio import McapSink
    from wire.protocol import decode_or_none, encode

    die_with_supervisor()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the caller's: it closes us
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    path, library, summarizer = pickle.loads(_read_frame(stdin)[1])
    sink = McapSink(Path(path), library=library)
    keys: list[str] = []
    add = summarizer.add if summarizer is not None else None
    try:
        while (frame := _read_frame(stdin))[0] != _END:
            kind, data = frame
            if kind == _OWN:
                for key, fields, log_ns in pickle.loads(data):
                    payload = encode(Message(*fields))
                    sink.write(key, payload, log_ns, log_ns, fields[2])
                    if add is not None:
                        add(key, decode_or_none(payload))
            elif kind == _MESSAGES:
                for key, payload, log_ns, pub_ns, seq in _unbatch(data, keys):
                    sink.write(key, payload, log_ns, pub_ns, seq)
                    if add is not None:
                        add(key, decode_or_none(payload))
            else:
                method, args = pickle.loads(data)
                getattr(sink, method)(*args)
    finally:
        sink.close()  # whatever stopped us, the file is finished (a readable recording)
    stdout.write(pickle.dumps(summarizer))
    stdout.flush()


if __name__ == "__main__":
    try:
        serve()
    except EOFError as exc:
        raise SystemExit(f"recording writer: {exc}") from None
