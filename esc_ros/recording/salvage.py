"""Recover every complete message of an MCAP file whose writer was killed.

A killed writer leaves no summary, no index and possibly half a record at the end. The file
is walked record by record from the start; each complete record is kept, and in a chunk cut
short the compressed prefix is decompressed as far as it goes, so the messages inside it that
were fully written are kept too. Everything is written again as a valid, indexed file, with
the original schemas, channels (and their metadata), message bytes, times and metadata.
"""

from __future__ import annotations

import importlib.util
import io
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from esc_common.errors import EscRosError
from esc_ros.recording.reader import MAGIC, recording_files
from esc_ros.recording.writer import file_summary, write_split_index

_RECORD_HEAD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQI")


class SalvageError(EscRosError, ValueError):
    """Not an MCAP file, or nothing in it can be recovered."""


@dataclass
class SalvageResult:
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    complete: bool = False  # the input had its footer: nothing was cut
    cut_offset: int | None = None  # where the last complete record ended
    size: int = 0
    cut_inside: str = ""  # what the cut went through: a chunk, a record header, ...

    def describe(self) -> str:
        topics = ", ".join(f"{t} {n}" for t, n in sorted(self.per_topic.items()))
        if self.complete:
            where = "the file was complete (it has its footer)"
        else:
            where = (f"cut at byte {self.cut_offset} of {self.size}"
                     + (f" (inside {self.cut_inside})" if self.cut_inside else ""))
        return f"recovered {self.messages} messages ({topics or 'none'}); {where}"


class _Collector:
    """Receives records in file order and writes them to the new file."""

    def __init__(self, writer: Writer, result: SalvageResult) -> None:
        self.writer, self.result = writer, result
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, tuple[int, str]] = {}

    def record(self, opcode: int, content: bytes) -> None:
        stream = ReadDataStream(io.BytesIO(content))
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(stream)
            if schema.id not in self.schemas:
                self.schemas[schema.id] = self.writer.register_schema(
                    name=schema.name, encoding=schema.encoding, data=schema.data)
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(stream)
            if channel.id not in self.channels:
                new_id = self.writer.register_channel(
                    topic=channel.topic, message_encoding=channel.message_encoding,
                    metadata=channel.metadata, schema_id=self.schemas.get(channel.schema_id, 0))
                self.channels[channel.id] = (new_id, channel.topic)
        elif opcode == Opcode.MESSAGE:
            message = Message.read(stream, len(content))
            if message.channel_id in self.channels:
                new_id, topic = self.channels[message.channel_id]
                self.writer.add_message(
                    channel_id=new_id, log_time=message.log_time, data=message.data,
                    publish_time=message.publish_time, sequence=message.sequence)
                self.result.messages += 1
                self.result.per_topic[topic] = self.result.per_topic.get(topic, 0) + 1
        elif opcode == Opcode.METADATA:
            metadata = Metadata.read(stream)
            self.writer.add_metadata(metadata.name, metadata.metadata)


def _records(data: bytes, start: int):
    """(opcode, content, end offset) of each complete record; stops at the first cut one."""
    offset = start
    while offset + _RECORD_HEAD.size <= len(data):
        opcode, length = _RECORD_HEAD.unpack_from(data, offset)
        content_start = offset + _RECORD_HEAD.size
        if content_start + length > len(data):
            yield opcode, data[content_start:], None
            return
        yield opcode, data[content_start:content_start + length], content_start + length
        offset = content_start + length


def _decompress(compression: str, data: bytes) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":  # a streaming decompressor yields what a cut frame holds
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        except zstandard.ZstdError:
            return b""
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(data)
    raise SalvageError(f"unknown chunk compression {compression!r}")


def _chunk_records(content: bytes) -> bytes:
    """The (possibly partial) uncompressed records of a Chunk record's content."""
    if len(content) < _CHUNK_HEAD.size + 4:
        return b""
    offset = _CHUNK_HEAD.size
    (name_length,) = struct.unpack_from("<I", content, offset)
    offset += 4
    compression = content[offset:offset + name_length].decode()
    offset += name_length + 8  # records length, which a cut chunk does not reach
    try:
        return _decompress(compression, content[offset:])
    except RuntimeError:
        return b""


def salvage(source: Path, target: Path) -> SalvageResult:
    data = Path(source).read_bytes()
    result = SalvageResult(size=len(data))
    if not data.startswith(MAGIC):
        raise SalvageError(f"{source}: not an MCAP file (no MCAP magic at the start)")
    header = Header(profile="", library="")
    with open(target, "wb") as stream:
        compressed = importlib.util.find_spec("zstandard") is not None
        writer = Writer(stream, compression=CompressionType.ZSTD if compressed
                        else CompressionType.NONE)
        collector = None
        last_end = len(MAGIC)
        for opcode, content, end in _records(data, len(MAGIC)):
            if end is None:
                result.cut_inside = f"a {Opcode(opcode).name.lower()} record" \
                    if opcode in Opcode._value2member_map_ else "a record"
            if opcode == Opcode.HEADER and end is not None:
                header = Header.read(ReadDataStream(io.BytesIO(content)))
                writer.start(profile=header.profile, library=header.library)
                collector = _Collector(writer, result)
                last_end = end
                continue
            if collector is None:
                raise SalvageError(f"{source}: no complete MCAP header record")
            if opcode == Opcode.CHUNK:
                for inner, inner_content, inner_end in _records(
                        _chunk_records(content), 0):
                    if inner_end is not None:
                        collector.record(inner, inner_content)
            elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                result.complete = True
                break
            elif end is not None:
                collector.record(opcode, content)
            if end is None:
                break
            last_end = end
        if collector is None:
            raise SalvageError(f"{source}: cut before the end of its MCAP header record")
        writer.finish()
    if not result.complete:
        result.cut_offset = last_end
        if not result.cut_inside and last_end < len(data):
            result.cut_inside = "a record header"
    return result


def salvage_recording(source: Path, target: Path) -> list[tuple[Path, SalvageResult]]:
    """A split recording (its folder or its metadata.yaml): every file salvaged into the
    folder ``target`` under its own name, and a metadata.yaml of what they now hold."""
    files = recording_files(source)
    target.mkdir(parents=True, exist_ok=True)
    results = [(target / file.name, salvage(file, target / file.name)) for file in files]
    write_split_index(target, [file_summary(path) for path, _ in results])
    return results
