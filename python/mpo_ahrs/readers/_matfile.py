"""Structural check of MATLAB v5 MAT files before scipy parses them.

scipy's compiled MAT reader trusts the data-type codes of the file's data elements: a corrupted
code crashes the interpreter (segmentation fault, found by the fuzz test with scipy 1.17) instead
of raising. Walking the element tags first (type codes valid, sizes inside their parent,
compressed elements inflating) turns such files into a ``LogError``. The walk inflates compressed
elements anyway, so it returns the file with them inflated, for scipy to parse without inflating
them again.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from pathlib import Path

from ._common import fail

__all__ = ["check_mat5"]

_MATRIX, _COMPRESSED = 14, 15
# miINT8 ... miUINT64, miMATRIX, miCOMPRESSED, miUTF8/16/32 (the MAT-file format's type codes).
_VALID_TYPES = {1, 2, 3, 4, 5, 6, 7, 9, 12, 13, _MATRIX, _COMPRESSED, 16, 17, 18}
_HEADER = 128
_MAX_INFLATED = 1 << 31  # refuse a compressed element that inflates beyond 2 GiB
_MAX_DEPTH = 64
# (content digest, checked bytes) of the last file checked.
_last: tuple[bytes, bytes] | None = None


def _walk(buf: bytes, start: int, end: int, endian: str, path: Path, depth: int, top: bool,
          out: list[bytes] | None = None) -> None:
    """Check the elements in ``buf[start:end]``; with ``out``, append each top-level element to
    it, compressed ones inflated."""
    if depth > _MAX_DEPTH:
        raise fail(path, "corrupted MAT file: data elements nested too deeply")
    pos = start
    tag = struct.Struct(endian + "II")
    while pos < end:
        if pos + 8 > end:
            raise fail(path, f"corrupted or truncated MAT file: cut data element tag at byte {pos}")
        first, second = tag.unpack_from(buf, pos)
        if first >> 16:  # small data element: type and size packed in 4 bytes, data in the next 4
            mtype, nbytes, body, size = first & 0xFFFF, first >> 16, pos + 4, 8
            if nbytes > 4:
                raise fail(path, f"corrupted MAT file: small data element of {nbytes} bytes at byte {pos}")
        else:
            mtype, nbytes, body = first, second, pos + 8
            # Elements are padded to 8 bytes, except compressed ones (and the file's last one).
            size = 8 + (nbytes if mtype == _COMPRESSED else (nbytes + 7) // 8 * 8)
        if mtype not in _VALID_TYPES:
            raise fail(path, f"corrupted MAT file: invalid data type {mtype} at byte {pos}")
        if body + nbytes > end:
            raise fail(path, f"corrupted or truncated MAT file: element at byte {pos} needs {nbytes} "
                             f"bytes, {max(end - body, 0)} remain")
        element = buf[pos: pos + size]
        if mtype == _MATRIX:
            _walk(buf, body, body + nbytes, endian, path, depth + 1, False)
        elif mtype == _COMPRESSED:
            if not top:
                raise fail(path, f"corrupted MAT file: compressed element inside a matrix at byte {pos}")
            try:
                d = zlib.decompressobj()
                inflated = d.decompress(buf[body: body + nbytes], _MAX_INFLATED)
            except zlib.error as e:
                raise fail(path, f"corrupted MAT file: compressed element at byte {pos}: {e}") from None
            if d.unconsumed_tail:
                raise fail(path, f"corrupted MAT file: compressed element at byte {pos} inflates too far")
            _walk(inflated, 0, len(inflated), endian, path, depth + 1, False)
            element = inflated
        if out is not None:
            out.append(element)
        pos += size


def check_mat5(path: str | Path) -> bytes:
    """The file's bytes, compressed elements inflated, after checking it is a structurally sound
    MATLAB v5 MAT file (``LogError`` otherwise). The last file checked is cached: format detection
    and the reader check the same file one after the other."""
    global _last
    p = Path(path)
    buf = p.read_bytes()
    digest = hashlib.blake2b(buf, digest_size=16).digest()  # keyed by content: never stale
    if _last is not None and _last[0] == digest:
        return _last[1]
    clean = _check(buf, p)
    _last = (digest, clean)
    return clean


def _check(buf: bytes, p: Path) -> bytes:
    if len(buf) < _HEADER or not buf.startswith(b"MATLAB 5.0 MAT-file"):
        raise fail(p, "not a MATLAB v5 MAT file (header missing or cut)")
    marker = buf[126:128]
    if marker not in (b"IM", b"MI"):
        raise fail(p, "corrupted MAT file header (no endian indicator)")
    parts = [buf[:_HEADER]]
    _walk(buf, _HEADER, len(buf), "<" if marker == b"IM" else ">", p, 0, True, parts)
    return b"".join(parts)
