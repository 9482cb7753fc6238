"""Message definitions, type hashes and CDR for the types we record, read from the ament prefix.

The schema of every channel is built the way rosbag2's ``LocalMessageDefinitionSource``
builds its ``ros2msg`` text, so a file of ours carries exactly what ``ros2 bag record`` writes
for the same types: the installed ``.msg`` text verbatim; then, depth first, each dependency
once, in sorted order of its name as the field type is written (``std_msgs/Header``; a bare
type gets its package: ``MultiArrayLayout`` in std_msgs is ``std_msgs/MultiArrayLayout``),
after a newline, a line of 80 '=' and ``MSG: <that name>``. Readers that match fully
qualified names exactly (Foxglove) depend on those names. The type hash is the RIHS01 string
from the installed type-description JSON. No rclpy needed.
"""

from __future__ import annotations

import json
import os
import re
import struct
import sys
from functools import cache
from pathlib import Path

FLOAT64 = "std_msgs/msg/Float64"
CLOCK = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
STRING = "std_msgs/msg/String"
TRANSITION_EVENT = "lifecycle_msgs/msg/TransitionEvent"  # a managed controller's transitions
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"  # a value per axis (several parameters)

_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}
# The type at the start of a field line: letters, digits, '_' and '/', an optional array
# suffix, then whitespace (what rosbag2 matches; comments and bounded strings never match).
_FIELD_TYPE = re.compile(r"\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_SEPARATOR = "=" * 80
_CDR_LE_HEADER = b"\x00\x01\x00\x00"
_FLOAT64_CDR = struct.Struct("<4sd")
_CLOCK_CDR = struct.Struct("<4siI")


def ament_prefixes() -> list[Path]:
    """AMENT_PREFIX_PATH, else the running interpreter's prefix (where the wheels put it)."""
    value = os.environ.get("AMENT_PREFIX_PATH", "")
    prefixes = [Path(p) for p in value.split(os.pathsep) if p]
    return prefixes or [Path(sys.prefix)]


def _interface_file(type_name: str, suffix: str) -> Path:
    package, kind, name = _split(type_name)
    for prefix in ament_prefixes():
        candidate = prefix / "share" / package / kind / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"{type_name}{suffix} not found under {', '.join(map(str, ament_prefixes()))}: install "
        f"the ros-jazzy-{package.replace('_', '-')} wheel or set AMENT_PREFIX_PATH"
    )


def _split(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) != 3:
        raise ValueError(f"type name {type_name!r} is not of the form pkg/msg/Type")
    return parts[0], parts[1], parts[2]


def _dependencies(text: str, package: str) -> list[str]:
    """The non-primitive field types of a .msg text, as written (bare ones get ``package/``),
    sorted and once each, as rosbag2 collects them."""
    found = set()
    for line in text.splitlines():
        match = _FIELD_TYPE.match(line)
        if match is None or match.group(1) in _PRIMITIVES:
            continue
        name = match.group(1)
        found.add(name if "/" in name else f"{package}/{name}")
    return sorted(found)


def _msg_file(name: str) -> Path:
    """``pkg/Type`` or ``pkg/msg/Type`` -> the installed .msg file."""
    parts = name.split("/")
    if len(parts) == 2:
        parts.insert(1, "msg")
    return _interface_file("/".join(parts), ".msg")


@cache
def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of ``pkg/msg/Type``, as rosbag2 writes it."""
    seen: set[str] = set()

    def with_dependencies(name: str, text: str) -> str:
        result = text
        for dependency in _dependencies(text, name.split("/")[0]):
            if dependency in seen:
                continue
            seen.add(dependency)
            result += (f"\n{_SEPARATOR}\nMSG: {dependency}\n"
                       + with_dependencies(dependency, _msg_file(dependency).read_text()))
        return result

    return with_dependencies(type_name, _msg_file(type_name).read_text())


@cache
def type_hash(type_name: str) -> str:
    description = json.loads(_interface_file(type_name, ".json").read_text())
    for entry in description["type_hashes"]:
        if entry["type_name"] == type_name:
            return entry["hash_string"]
    raise ValueError(f"no type hash for {type_name} in its type description")


def encode_float64(value: float) -> bytes:
    """CDR (little endian) of std_msgs/msg/Float64: encapsulation header, then the double."""
    return _FLOAT64_CDR.pack(_CDR_LE_HEADER, value)


def decode_float64(data: bytes) -> float:
    if len(data) < _FLOAT64_CDR.size or data[:2] not in (b"\x00\x01", b"\x00\x00"):
        raise ValueError(f"not a CDR std_msgs/msg/Float64 ({len(data)} bytes)")
    if data[:2] == b"\x00\x00":  # big-endian CDR, allowed by the spec though rare
        return struct.unpack(">d", data[4:12])[0]
    return _FLOAT64_CDR.unpack_from(data)[1]


def encode_string(text: str) -> bytes:
    """CDR of std_msgs/msg/String: uint32 length (with the NUL), the UTF-8 bytes, NUL."""
    raw = text.encode() + b"\0"
    return _CDR_LE_HEADER + struct.pack("<I", len(raw)) + raw


def decode_string(data: bytes) -> str:
    if len(data) < 8 or data[:2] not in (b"\x00\x01", b"\x00\x00"):
        raise ValueError(f"not a CDR std_msgs/msg/String ({len(data)} bytes)")
    (length,) = struct.unpack_from("<I" if data[:2] == b"\x00\x01" else ">I", data, 4)
    if length == 0 or 8 + length > len(data):
        raise ValueError(f"not a CDR std_msgs/msg/String ({len(data)} bytes)")
    return data[8:8 + length - 1].decode()


def decode_clock(data: bytes) -> int:
    """rosgraph_msgs/msg/Clock CDR (little endian) -> time in ns."""
    _, sec, nanosec = _CLOCK_CDR.unpack_from(data)
    return sec * 1_000_000_000 + nanosec


def encode_clock(t_ns: int) -> bytes:
    """CDR of rosgraph_msgs/msg/Clock (builtin_interfaces/Time: int32 sec, uint32 nanosec)."""
    sec, nanosec = divmod(t_ns, 1_000_000_000)
    return _CLOCK_CDR.pack(_CDR_LE_HEADER, sec, nanosec)


def encode_float64_array(values, label: str) -> bytes:
    """CDR of std_msgs/msg/Float64MultiArray with one labelled dimension (what the nodes
    publish for several axes): dim = [(label, n, n)], data_offset 0, the n doubles."""
    raw = label.encode() + b"\0"
    n = len(values)
    body = struct.pack("<II", 1, len(raw)) + raw
    body += b"\0" * (-len(body) % 4) + struct.pack("<III", n, n, 0)
    body += struct.pack("<I", n)
    body += b"\0" * (-len(body) % 8) + struct.pack(f"<{n}d", *values)
    return _CDR_LE_HEADER + body


def decode_float64_array(data: bytes) -> tuple[list[float], list[str]]:
    """(data, labels of layout.dim) of a CDR std_msgs/msg/Float64MultiArray; alignment is
    relative to the end of the 4-byte encapsulation header, as CDR has it."""
    if len(data) < 16 or data[:2] not in (b"\x00\x01", b"\x00\x00"):
        raise ValueError(f"not a CDR std_msgs/msg/Float64MultiArray ({len(data)} bytes)")
    order = "<" if data[:2] == b"\x00\x01" else ">"
    body, offset = data[4:], 0

    def take(fmt: str, align: int):
        nonlocal offset
        offset += -offset % align
        values = struct.unpack_from(order + fmt, body, offset)
        offset += struct.calcsize(order + fmt)
        return values

    labels = []
    for _ in range(take("I", 4)[0]):
        (length,) = take("I", 4)
        labels.append(body[offset:offset + length - 1].decode())
        offset += length
        take("II", 4)  # size, stride
    take("I", 4)  # data_offset
    (n,) = take("I", 4)
    return list(take(f"{n}d", 8)) if n else [], labels
