"""flax's `serialization.to_bytes`, streamed: the same bytes, without the copies.

A checkpoint of the `quick` preset's 5 seeds is 1.5 GB, nearly all replay.
`flax.serialization.to_bytes` copies every array four times on the way to one
`bytes` object (to numpy, `tobytes`, the inner msgpack tuple, the outer one).
`to_chunks` yields the same msgpack stream as a sequence of buffers, each
array's data as a view of the array itself, so a file can be written from it
directly; `flax.serialization.from_bytes` reads it back unchanged.

The format (flax.serialization): the target's state dict as a msgpack map;
an array leaf is msgpack ext type 1 (a numpy scalar: 3) holding the msgpack
tuple (shape, dtype name, C-order bytes); an array over
`flax.serialization.MAX_CHUNK_SIZE` bytes becomes a map of flat chunks.
`tests/test_serialize.py` checks the bytes equal flax's.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

import jax
import msgpack
import numpy as np
from flax import serialization

EXT_NDARRAY, EXT_NPSCALAR = 1, 3  # flax.serialization._MsgpackExtType
_FIXEXT = {1: 0xD4, 2: 0xD5, 4: 0xD6, 8: 0xD7, 16: 0xD8}


def _ext_header(code: int, n: int) -> bytes:
    """msgpack's ext header for `n` bytes of type `code` (the smallest form, as msgpack packs)."""
    if n in _FIXEXT:
        return bytes((_FIXEXT[n], code))
    if n < 1 << 8:
        return struct.pack(">BBb", 0xC7, n, code)
    if n < 1 << 16:
        return struct.pack(">BHb", 0xC8, n, code)
    return struct.pack(">BIb", 0xC9, n, code)


def _bin_header(n: int) -> bytes:
    if n < 1 << 8:
        return struct.pack(">BB", 0xC4, n)
    if n < 1 << 16:
        return struct.pack(">BH", 0xC5, n)
    return struct.pack(">BI", 0xC6, n)


def _array(arr: np.ndarray, code: int) -> Iterator:
    """flax's `_ndarray_to_bytes` in an ext: the header, then a view of the data."""
    if arr.dtype.hasobject or arr.dtype.isalignedstruct:
        raise ValueError("object and structured dtypes cannot be serialised")
    arr = np.asarray(arr, order="C")  # (ascontiguousarray would make a scalar 1-d)
    head = (b"\x93"  # a fixarray of 3: (shape, dtype name, bytes)
            + msgpack.packb(arr.shape) + msgpack.packb(arr.dtype.name, use_bin_type=True)
            + _bin_header(arr.nbytes))
    yield _ext_header(code, len(head) + arr.nbytes) + head
    yield memoryview(arr.reshape(-1).view(np.uint8))


def _chunked(arr: np.ndarray) -> dict:
    """flax's map of flat chunks for an array over MAX_CHUNK_SIZE bytes (`_chunk`)."""
    size = max(1, int(serialization.MAX_CHUNK_SIZE / arr.dtype.itemsize))
    flat = arr.reshape(-1)
    return {"__msgpack_chunked_array__": True,
            "shape": {str(i): d for i, d in enumerate(arr.shape)},
            "chunks": {str(i): flat[j:j + size]
                       for i, j in enumerate(range(0, flat.size, size))}}


def _tree(node, packer: msgpack.Packer) -> Iterator:
    if isinstance(node, dict):
        yield packer.pack_map_header(len(node))
        for k, v in node.items():
            yield packer.pack(k)
            yield from _tree(v, packer)
    elif isinstance(node, (np.ndarray, jax.Array)):
        arr = np.asarray(node)
        if arr.nbytes > serialization.MAX_CHUNK_SIZE:
            yield from _tree(_chunked(arr), packer)
        else:
            yield from _array(arr, EXT_NDARRAY)
    elif isinstance(node, np.generic):
        yield from _array(np.asarray(node), EXT_NPSCALAR)
    else:
        yield packer.pack(node)


def to_chunks(target) -> Iterator:
    """The bytes of `flax.serialization.to_bytes(target)`, as buffers in order."""
    packer = msgpack.Packer(use_bin_type=True, strict_types=True, autoreset=True)
    yield from _tree(serialization.to_state_dict(target), packer)
