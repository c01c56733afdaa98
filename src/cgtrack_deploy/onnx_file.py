"""The header of an ONNX file (opsets and metadata_props) read straight from its protobuf, without the onnx package.

A device has onnxruntime but not necessarily `onnx`, and onnxruntime does not expose a model's opset; both are
needed to check a file's contract before any session exists. Only the top level of the ModelProto is walked;
the graph (the bulk of the file) is skipped with a seek.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import BinaryIO, Dict, Iterator, Optional, Tuple, Union

from .errors import ModelFileError

# ModelProto field numbers (onnx.proto3) and the wire types used here.
_OPSET_IMPORT, _METADATA_PROPS, _GRAPH = 8, 14, 7
_VARINT, _FIXED64, _LEN, _FIXED32 = 0, 1, 2, 5


@dataclass
class OnnxHeader:
    opsets: Dict[str, int] = field(default_factory=dict)  # domain ("" = ai.onnx) -> version
    metadata: Dict[str, str] = field(default_factory=dict)
    has_graph: bool = False


Buffer = Union[bytes, memoryview]
FieldValue = Union[int, Buffer]


def _varint(data: Buffer, pos: int) -> Tuple[int, int]:
    value, shift = 0, 0
    while True:
        if pos >= len(data):
            raise ValueError("varint runs past the end")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint longer than 64 bits")


def _read_varint(stream: BinaryIO) -> int:
    value, shift = 0, 0
    while True:
        byte = stream.read(1)
        if not byte:
            raise EOFError
        value |= (byte[0] & 0x7F) << shift
        if not byte[0] & 0x80:
            return value
        shift += 7
        if shift > 63:
            raise ValueError("varint longer than 64 bits")


def _fields(data: Buffer) -> Iterator[Tuple[int, int, FieldValue]]:
    """(field number, wire type, value) of a small embedded message; value is int or bytes."""
    pos = 0
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        value: FieldValue
        if wire == _VARINT:
            value, pos = _varint(data, pos)
        elif wire == _LEN:
            length, pos = _varint(data, pos)
            value, pos = data[pos : pos + length], pos + length
        elif wire in (_FIXED64, _FIXED32):
            size = 8 if wire == _FIXED64 else 4
            value, pos = data[pos : pos + size], pos + size
        else:
            raise ValueError(f"wire type {wire}")
        yield number, wire, value


def _strings(data: Buffer) -> Dict[int, FieldValue]:
    return {number: value for number, _wire, value in _fields(data)}


def _text(entry: Dict[int, FieldValue], number: int) -> str:
    value = entry.get(number, b"")
    if isinstance(value, int):
        raise ValueError(f"field {number} is a number where text belongs")
    return bytes(value).decode("utf-8")


def _number(entry: Dict[int, FieldValue], number: int) -> int:
    value = entry.get(number, 0)
    if not isinstance(value, int):
        raise ValueError(f"field {number} is bytes where a number belongs")
    return value


def _top_level(stream: BinaryIO, size: int, read: Tuple[int, ...]) -> Iterator[Tuple[int, int, int, Optional[bytes]]]:
    """(field number, start offset, end offset, payload) of each top-level field of the ModelProto in `stream`;
    the payload is read only for the length-delimited fields numbered in `read` (None otherwise: the graph is
    skipped with a seek). EOFError for a field that runs past `size`."""
    while stream.tell() < size:
        start = stream.tell()
        key = _read_varint(stream)
        number, wire = key >> 3, key & 7
        payload = None
        if wire == _VARINT:
            _read_varint(stream)
        elif wire in (_FIXED64, _FIXED32):
            stream.seek(8 if wire == _FIXED64 else 4, os.SEEK_CUR)
        elif wire == _LEN:
            length = _read_varint(stream)
            if stream.tell() + length > size:
                raise EOFError
            if number in read:
                payload = stream.read(length)
            else:
                stream.seek(length, os.SEEK_CUR)
        else:
            raise ValueError(f"wire type {wire}")
        yield number, start, stream.tell(), payload


def read_header(path) -> OnnxHeader:
    """Opsets and metadata of the ONNX file at `path`; ModelFileError if it is not a readable ONNX model."""
    path = os.fspath(path)
    header = OnnxHeader()
    try:
        with open(path, "rb") as stream:
            for number, _, _, payload in _top_level(stream, os.path.getsize(path), (_OPSET_IMPORT, _METADATA_PROPS)):
                header.has_graph |= number == _GRAPH
                if payload is None:
                    continue
                entry = _strings(payload)
                if number == _OPSET_IMPORT:
                    header.opsets[_text(entry, 1)] = _number(entry, 2)
                else:
                    header.metadata[_text(entry, 1)] = _text(entry, 2)
    except EOFError:
        raise ModelFileError(f"{path}: truncated ONNX file (ends inside a field)") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{path}: not an ONNX model (unreadable protobuf: {e})") from None
    if not header.has_graph or "" not in header.opsets:
        raise ModelFileError(f"{path}: not an ONNX model (no graph or no ai.onnx opset)")
    return header


_GRAPH_NODE, _NODE_OP_TYPE = 1, 4  # GraphProto.node, NodeProto.op_type


def op_counts(path) -> Dict[str, int]:
    """How many nodes of each op type the main graph of the ONNX file at `path` has (subgraphs not counted)."""
    path = os.fspath(path)
    with open(path, "rb") as stream:
        data = memoryview(stream.read())  # slices of a memoryview are views: the initializers are not copied
    counts: Dict[str, int] = {}
    try:
        for number, wire, graph in _fields(data):
            if number != _GRAPH or wire != _LEN or isinstance(graph, int):
                continue
            for graph_field, kind, node in _fields(graph):
                if graph_field == _GRAPH_NODE and kind == _LEN and not isinstance(node, int):
                    op_type = _text(_strings(node), _NODE_OP_TYPE)
                    counts[op_type] = counts.get(op_type, 0) + 1
    except (ValueError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{path}: not an ONNX model (unreadable protobuf: {e})") from None
    return counts


def _encode_varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _len_field(number: int, payload: bytes) -> bytes:
    return _encode_varint(number << 3 | _LEN) + _encode_varint(len(payload)) + payload


def replace_metadata(path, entries: Dict[str, str]) -> None:
    """Rewrite the ONNX file at `path` with the metadata_props `entries` set (added or replaced), everything else
    copied byte for byte; atomic (a temporary file renamed into place). No onnx package needed: the top level of
    the ModelProto is copied field by field, the graph without being parsed."""
    from .atomic import atomic_output

    path = os.fspath(path)
    read_header(path)  # a readable ONNX model, or ModelFileError
    size = os.path.getsize(path)
    with open(path, "rb") as source, atomic_output(path, suffix=".tmp.onnx") as tmp, open(tmp, "wb") as target:
        for _, start, end, payload in list(_top_level(source, size, (_METADATA_PROPS,))):
            if payload is not None and _text(_strings(payload), 1) in entries:
                continue  # replaced below
            source.seek(start)
            remaining = end - start
            while remaining:
                chunk = source.read(min(remaining, 1 << 20))
                target.write(chunk)
                remaining -= len(chunk)
        for key_text, value in entries.items():
            prop = _len_field(1, key_text.encode("utf-8")) + _len_field(2, value.encode("utf-8"))
            target.write(_len_field(_METADATA_PROPS, prop))
