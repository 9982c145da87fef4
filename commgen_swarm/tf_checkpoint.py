"""A dependency-free reader of TensorFlow checkpoint bundles (the "V2" format).

A checkpoint saved with ``tf.train.Saver`` (format V2) is a *prefix* with two kinds of files:

* ``PREFIX.index`` -- an immutable sorted key/value table in LevelDB's SSTable layout. Keys are
  variable names; the value of the empty key is a ``BundleHeaderProto`` (number of data shards,
  byte order), every other value a ``BundleEntryProto`` saying where the variable's bytes are:
  ``dtype``, ``shape``, ``shard_id``, ``offset``, ``size``, ``crc32c``;
* ``PREFIX.data-SSSSS-of-NNNNN`` -- the shards: tensors as raw little-endian bytes, back to back.

This module parses just enough of both formats to read such a checkpoint into numpy arrays:
the SSTable footer, index block and data blocks (prefix-compressed keys with restart arrays;
TensorFlow writes them uncompressed), and the protobuf wire format (varints, fixed-width and
length-delimited fields). Numeric dtypes only (floats, signed and unsigned ints, bool); strings,
partitioned (sliced) variables and compressed blocks are refused with a :class:`CheckpointError`.

    >>> weights = read_checkpoint("path/to/network_01900000")   # {name: np.ndarray}

It was written from the public descriptions of the LevelDB table format and of TensorFlow's
``tensor_bundle.proto``; it is what lets :mod:`commgen_swarm.policies.ga3c` use GA3C-CADRL's
pretrained weights without TensorFlow.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

TABLE_MAGIC = 0xDB4775248B80FB57
"""Last 8 bytes of every LevelDB-format table (little-endian)."""
FOOTER_SIZE = 48
"""Two block handles padded to 40 bytes, then the magic."""
BLOCK_TRAILER_SIZE = 5
"""After each block: 1 byte compression type, 4 bytes masked crc32c."""
NO_COMPRESSION = 0

# TensorFlow's DataType enum values (types.proto) that this reader understands.
NUMPY_DTYPES: dict[int, np.dtype] = {
    1: np.dtype("<f4"),   # DT_FLOAT
    2: np.dtype("<f8"),   # DT_DOUBLE
    3: np.dtype("<i4"),   # DT_INT32
    4: np.dtype("u1"),    # DT_UINT8
    5: np.dtype("<i2"),   # DT_INT16
    6: np.dtype("i1"),    # DT_INT8
    9: np.dtype("<i8"),   # DT_INT64
    10: np.dtype("?"),    # DT_BOOL
    17: np.dtype("<u2"),  # DT_UINT16
    22: np.dtype("<u4"),  # DT_UINT32
    23: np.dtype("<u8"),  # DT_UINT64
}
DTYPE_NAMES = {7: "string", 8: "complex64", 14: "bfloat16", 18: "complex128", 19: "half", 20: "resource",
               21: "variant"}

# protobuf wire types
VARINT, FIXED64, LENGTH_DELIMITED, FIXED32 = 0, 1, 2, 5


class CheckpointError(ValueError):
    """The files are not a checkpoint this reader can read (corrupt, or an unsupported feature)."""


# =========================================================================== protobuf wire format
def read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    """Decode a base-128 varint at ``buf[pos:]`` -> (value, position after it)."""
    value, shift = 0, 0
    while True:
        if pos >= len(buf):
            raise CheckpointError("truncated varint")
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise CheckpointError("varint longer than 10 bytes")


def as_signed64(value: int) -> int:
    """Reinterpret an unsigned 64-bit varint as the int64 it encodes (negative numbers)."""
    return value - (1 << 64) if value >= 1 << 63 else value


def parse_message(buf: bytes) -> dict[int, list]:
    """Split one protobuf message into {field number: [raw values in order]}.

    Varint fields give ints, fixed32/fixed64 fields give ints (unsigned), length-delimited
    fields give ``bytes`` (a sub-message, a string or a packed array: the schema decides).
    """
    fields: dict[int, list] = {}
    pos = 0
    while pos < len(buf):
        tag, pos = read_varint(buf, pos)
        number, wire_type = tag >> 3, tag & 7
        if wire_type == VARINT:
            value, pos = read_varint(buf, pos)
        elif wire_type == FIXED64:
            value, pos = struct.unpack_from("<Q", buf, pos)[0], pos + 8
        elif wire_type == FIXED32:
            value, pos = struct.unpack_from("<I", buf, pos)[0], pos + 4
        elif wire_type == LENGTH_DELIMITED:
            length, pos = read_varint(buf, pos)
            value, pos = bytes(buf[pos:pos + length]), pos + length
        else:
            raise CheckpointError(f"unsupported protobuf wire type {wire_type} (field {number})")
        if pos > len(buf):
            raise CheckpointError(f"truncated protobuf field {number}")
        fields.setdefault(number, []).append(value)
    return fields


def last_int(fields: dict[int, list], number: int, default: int = 0) -> int:
    """A scalar int field (protobuf keeps the last occurrence)."""
    values = fields.get(number)
    return int(values[-1]) if values else default


# =========================================================================== crc32c (Castagnoli)
def _crc32c_table() -> tuple[int, ...]:
    poly = 0x82F63B78  # reversed Castagnoli polynomial
    table = []
    for n in range(256):
        crc = n
        for _ in range(8):
            crc = (crc >> 1) ^ poly if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC32C_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    """CRC-32C of ``data`` (pure Python: about 0.1 s per MB)."""
    crc = 0xFFFFFFFF
    table = _CRC32C_TABLE
    for byte in data:
        crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def unmask_crc(masked: int) -> int:
    """LevelDB and TensorFlow store CRCs "masked" (rotated and offset); undo that."""
    rot = (masked - 0xA282EAD8) & 0xFFFFFFFF
    return ((rot >> 17) | (rot << 15)) & 0xFFFFFFFF


# =========================================================================== SSTable
@dataclass(frozen=True)
class BlockHandle:
    """Where a block lies in the table file (size excludes the 5-byte trailer)."""

    offset: int
    size: int


def read_block_handle(buf: bytes, pos: int = 0) -> tuple[BlockHandle, int]:
    offset, pos = read_varint(buf, pos)
    size, pos = read_varint(buf, pos)
    return BlockHandle(offset, size), pos


def read_footer(table: bytes) -> tuple[BlockHandle, BlockHandle]:
    """(metaindex handle, index handle) from the last 48 bytes of a table file."""
    if len(table) < FOOTER_SIZE:
        raise CheckpointError(f"index file too short for a table footer ({len(table)} bytes)")
    footer = table[-FOOTER_SIZE:]
    (magic,) = struct.unpack_from("<Q", footer, FOOTER_SIZE - 8)
    if magic != TABLE_MAGIC:
        raise CheckpointError(f"not an SSTable (bad magic {magic:#x})")
    metaindex, pos = read_block_handle(footer, 0)
    index, _ = read_block_handle(footer, pos)
    return metaindex, index


def read_block(table: bytes, handle: BlockHandle) -> bytes:
    """The contents of one block, its trailer checked (uncompressed blocks only)."""
    end = handle.offset + handle.size
    if end + BLOCK_TRAILER_SIZE > len(table):
        raise CheckpointError(f"block at {handle.offset} (+{handle.size}) runs past the end of the file")
    contents = table[handle.offset:end]
    compression = table[end]
    (masked,) = struct.unpack_from("<I", table, end + 1)
    if compression != NO_COMPRESSION:
        raise CheckpointError(
            f"block at offset {handle.offset} is compressed (type {compression}); TensorFlow bundles are "
            "written uncompressed and this reader does not decompress")
    if crc32c(table[handle.offset:end + 1]) != unmask_crc(masked):
        raise CheckpointError(f"checksum mismatch in the table block at offset {handle.offset}")
    return contents


def block_entries(block: bytes) -> list[tuple[bytes, bytes]]:
    """All (key, value) pairs of a block, in order.

    Layout: entries ``varint shared | varint unshared | varint value_len | key suffix | value``,
    each key sharing ``shared`` leading bytes with the previous key (0 at a restart point), then
    the restart offsets (uint32 each) and their count (uint32).
    """
    if len(block) < 4:
        raise CheckpointError("table block too short")
    (num_restarts,) = struct.unpack_from("<I", block, len(block) - 4)
    entries_end = len(block) - 4 - 4 * num_restarts
    if entries_end < 0:
        raise CheckpointError("table block restart array is larger than the block")
    restarts = set(struct.unpack_from(f"<{num_restarts}I", block, entries_end))
    entries, pos, key = [], 0, b""
    while pos < entries_end:
        at_restart = pos in restarts
        shared, pos = read_varint(block, pos)
        unshared, pos = read_varint(block, pos)
        value_len, pos = read_varint(block, pos)
        if shared > len(key) or (at_restart and shared):
            raise CheckpointError("table block entry shares more key bytes than it can")
        key = key[:shared] + block[pos:pos + unshared]
        pos += unshared
        value = block[pos:pos + value_len]
        pos += value_len
        if pos > entries_end:
            raise CheckpointError("table block entry runs into the restart array")
        entries.append((bytes(key), bytes(value)))
    return entries


def read_table(table: bytes) -> dict[bytes, bytes]:
    """Every key/value pair of an SSTable file: footer -> index block -> data blocks."""
    _, index_handle = read_footer(table)
    out: dict[bytes, bytes] = {}
    for _, handle_bytes in block_entries(read_block(table, index_handle)):
        handle, _ = read_block_handle(handle_bytes)
        out.update(block_entries(read_block(table, handle)))
    return out


# =========================================================================== bundle
@dataclass(frozen=True)
class BundleEntry:
    """One tensor's ``BundleEntryProto``."""

    dtype: int
    shape: tuple[int, ...]
    shard_id: int
    offset: int
    size: int
    crc32c: int | None
    sliced: bool


def parse_shape(buf: bytes) -> tuple[int, ...]:
    """``TensorShapeProto``: repeated ``dim`` (2) messages with ``size`` (1); field 3 = unknown rank."""
    fields = parse_message(buf)
    if last_int(fields, 3):
        raise CheckpointError("tensor of unknown rank")
    return tuple(as_signed64(last_int(parse_message(d), 1)) for d in fields.get(2, []))


def parse_entry(buf: bytes) -> BundleEntry:
    """``BundleEntryProto``: dtype 1, shape 2, shard_id 3, offset 4, size 5, crc32c 6 (fixed32),
    slices 7."""
    fields = parse_message(buf)
    shape = parse_shape(fields[2][-1]) if 2 in fields else ()
    crc = fields.get(6)
    return BundleEntry(
        dtype=last_int(fields, 1), shape=shape, shard_id=last_int(fields, 3),
        offset=last_int(fields, 4), size=last_int(fields, 5),
        crc32c=int(crc[-1]) if crc else None, sliced=bool(fields.get(7)),
    )


def parse_header(buf: bytes) -> tuple[int, int]:
    """``BundleHeaderProto`` -> (num_shards (1), endianness (2): 0 little, 1 big)."""
    fields = parse_message(buf)
    return last_int(fields, 1, 1), last_int(fields, 2)


def shard_path(prefix: str | Path, shard_id: int, num_shards: int) -> Path:
    return Path(f"{prefix}.data-{shard_id:05d}-of-{num_shards:05d}")


def decode_tensor(name: str, entry: BundleEntry, raw: bytes) -> np.ndarray:
    """The raw little-endian bytes of one tensor -> an array of its dtype and shape."""
    if entry.dtype not in NUMPY_DTYPES:
        kind = DTYPE_NAMES.get(entry.dtype, f"enum {entry.dtype}")
        raise CheckpointError(f"variable {name!r} has dtype {kind}, which this reader does not support")
    dtype = NUMPY_DTYPES[entry.dtype]
    count = int(np.prod(entry.shape, dtype=np.int64))
    if count * dtype.itemsize != len(raw):
        raise CheckpointError(
            f"variable {name!r}: {len(raw)} bytes for shape {entry.shape} of {dtype} "
            f"({count * dtype.itemsize} expected)")
    return np.frombuffer(raw, dtype=dtype).reshape(entry.shape).astype(dtype.newbyteorder("="))


def read_index(prefix: str | Path) -> tuple[int, dict[str, BundleEntry]]:
    """(number of data shards, {variable name: entry}) from ``PREFIX.index``."""
    index_path = Path(f"{prefix}.index")
    if not index_path.is_file():
        raise FileNotFoundError(f"no checkpoint index at {index_path}")
    table = read_table(index_path.read_bytes())
    if b"" not in table:
        raise CheckpointError(f"{index_path} has no bundle header (not a TensorFlow V2 checkpoint?)")
    num_shards, endianness = parse_header(table.pop(b""))
    if endianness != 0:
        raise CheckpointError(f"{index_path} was written big-endian; only little-endian bundles are read")
    return num_shards, {key.decode("utf-8"): parse_entry(value) for key, value in table.items()}


def read_checkpoint(
    prefix: str | Path, names: Iterable[str] | None = None, verify_checksums: bool = True,
) -> dict[str, np.ndarray]:
    """The variables of the checkpoint ``prefix`` (the path without ``.index``) as numpy arrays.

    names: only these variables (default: all; a missing name is a KeyError).
    verify_checksums: check each tensor's crc32c (pure Python, about 0.1 s per MB read).
    Raises :class:`CheckpointError` for unsupported dtypes, sliced variables or corruption.
    """
    num_shards, entries = read_index(prefix)
    if names is not None:
        wanted = list(names)
        missing = [n for n in wanted if n not in entries]
        if missing:
            raise KeyError(f"checkpoint {prefix} has no variable(s) {missing}")
        entries = {n: entries[n] for n in wanted}
    shards: dict[int, bytes] = {}
    out: dict[str, np.ndarray] = {}
    for name, entry in sorted(entries.items()):
        if entry.sliced:
            raise CheckpointError(f"variable {name!r} is partitioned into slices, which this reader does not support")
        if entry.shard_id not in shards:
            shards[entry.shard_id] = shard_path(prefix, entry.shard_id, num_shards).read_bytes()
        data = shards[entry.shard_id]
        if entry.offset + entry.size > len(data):
            raise CheckpointError(f"variable {name!r} runs past the end of its data shard")
        raw = data[entry.offset:entry.offset + entry.size]
        if verify_checksums and entry.crc32c is not None and crc32c(raw) != unmask_crc(entry.crc32c):
            raise CheckpointError(f"checksum mismatch for variable {name!r}")
        out[name] = decode_tensor(name, entry, raw)
    return out
