"""Reading a recording: open with clear errors, check every chunk, iterate messages decoded.

Every recording tool answers a missing, foreign, truncated or corrupt file the same way: one
`BadInput` line naming the file and what is wrong, and exit code `EXIT_BAD_INPUT` (2), never a
traceback. `open_mcap` gives the `mcap` package's seeking reader (CRCs checked) for a file it
accepts, `verify` reads every chunk without decoding a message, `iter_messages` decodes the
messages of known types.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader, make_reader

from shared import messages, topics
from shared.recording.chunks import read_chunk
from shared.recording.format import msgtype_of_schema
from shared.recording.layout import MAGIC

EXIT_BAD_INPUT = 2
# What damaged bytes make the mcap readers raise: their own errors, short reads (struct), bad
# UTF-8 or CRC mismatches (ValueError), damaged zstd or lz4 frames (ZstdError, RuntimeError),
# absurd lengths (OverflowError, MemoryError) and dangling ids (KeyError).
READ_ERRORS = (McapError, struct.error, EOFError, ValueError, zstandard.ZstdError, RuntimeError, OverflowError,
               MemoryError, KeyError)


class BadInput(Exception):
    """A file that cannot be read as an MCAP recording; the message names the file."""


def check_mcap(path: str | Path) -> Path:
    """The path, if it looks like a complete MCAP file: magic at both ends. Raises BadInput otherwise."""
    p = Path(path)
    with os_errors(p):
        size = p.stat().st_size
        with p.open("rb") as f:
            head = f.read(len(MAGIC))
            f.seek(max(0, size - len(MAGIC)))
            tail = f.read(len(MAGIC))
    if head != MAGIC:
        raise BadInput(f"{p}: not an MCAP file (no MCAP magic at the start)")
    if size < 2 * len(MAGIC) or tail != MAGIC:
        raise BadInput(f"{p}: truncated MCAP file (no footer): the recorder did not finish writing it; "
                       f"`mason recover {p}` rewrites it complete")
    return p


@contextmanager
def os_errors(path: str | Path) -> Iterator[None]:
    """Turn the errors of opening or reading `path` (missing, a directory, unreadable) into a BadInput naming it."""
    try:
        yield
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except IsADirectoryError:
        raise BadInput(f"{path}: is a directory, not an MCAP file; pass one of the .mcap files in it") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read: {exc.strerror or exc}") from None


@contextmanager
def read_errors(path: str | Path) -> Iterator[None]:
    """Turn the errors a corrupt file raises inside the mcap reader into one BadInput naming the file."""
    try:
        yield
    except READ_ERRORS as exc:
        raise BadInput(f"{path}: corrupt MCAP file: {describe_error(exc)}") from None


def describe_error(exc: BaseException) -> str:
    """What a read error means, in words: a short read is the file ending early."""
    if isinstance(exc, (EndOfFile, EOFError)):
        return "a record or the summary reaches past the end of the file"
    return str(exc) or type(exc).__name__


@contextmanager
def open_mcap(path: str | Path) -> Iterator[SeekingReader]:
    """A seeking reader that checks chunk CRCs, for a file `check_mcap` accepts."""
    p = check_mcap(path)
    with p.open("rb") as f, read_errors(p):
        reader = make_reader(f, validate_crcs=True)
        assert isinstance(reader, SeekingReader)
        if reader.get_summary() is None:
            raise BadInput(f"{p}: MCAP file without a summary section")
        yield reader


def verify(path: str | Path) -> None:
    """Check every chunk (length, compression, CRC) without decoding a message: a tool that is
    about to act on a file (play) learns it is damaged before it starts, not halfway."""
    with open_mcap(path) as reader, Path(path).open("rb") as f, read_errors(path):
        summary = reader.get_summary()
        assert summary is not None
        for ci in summary.chunk_indexes:
            read_chunk(f, ci)


def mason_metadata(path: Path) -> dict[str, str]:
    """The file's `mason` metadata record (run name, run id, versions); empty without one."""
    with open_mcap(path) as reader:
        return next((dict(m.metadata) for m in reader.iter_metadata() if m.name == "mason"), {})


def iter_messages(path: str | Path, keys: set[str] | None = None) -> Iterator[tuple[str, Any, int, int]]:
    """(relative key, decoded message, log_time_ns, publish_time_ns) for every known-typed message. The
    message's class is the one its key's topic carries, so it is typed Any: callers branch on the key."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages():
            key = channel.topic.lstrip("/")
            if keys is not None and key not in keys:
                continue
            topic = topics.lookup(key)
            if schema is None or topic is None:
                continue
            cls: Any = messages.message_type(msgtype_of_schema(schema.name))
            decoded = cls.decode(msg.data)
            yield key, decoded, msg.log_time, msg.publish_time
