"""A small, dependency-free PNG reader and writer (zlib + struct + numpy).

Blender-safe: imports only numpy and the standard library (and :mod:`gen.formats.fileio` for the
atomic write), so the scene renderer can write BOP ``rgb/``, ``depth/`` and ``mask/`` images
from inside Blender's own Python, which has no PIL.

Written: 8-bit grey, grey+alpha, RGB and RGBA from uint8 arrays; 16-bit from uint16 arrays
(stored big-endian as PNG requires; BOP depth images are 16-bit grey). One filter type for
every row (``'none'``, ``'sub'``, ``'up'``, ``'average'`` or ``'paeth'``, all vectorised).
Read: non-interlaced 8- and 16-bit grey, grey+alpha, RGB and RGBA with any mix of the five
filter types (so files from PIL, OpenCV or bop_toolkit load). Palette images, bit depths
below 8 and Adam7 interlacing raise :class:`PngError` naming the file and the feature.
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

from ..errors import FormatError

from .fileio import atomic_write_bytes

SIGNATURE = b"\x89PNG\r\n\x1a\n"
CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}          # PNG colour type -> samples per pixel
COLOR_TYPES = {1: 0, 2: 4, 3: 2, 4: 6}        # samples per pixel -> PNG colour type
FILTERS = {"none": 0, "sub": 1, "up": 2, "average": 3, "paeth": 4}


class PngError(FormatError):
    """A file that is not a PNG this module reads, or an array it cannot write; names the file."""


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _paeth(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """PNG Paeth predictor on int16 arrays (a = left, b = up, c = up-left)."""
    p = a + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))


def _encode(raw: np.ndarray, bpp: int, ftype: int) -> np.ndarray:
    """Filter (h, row_bytes) uint8 scanlines; returns (h, 1 + row_bytes) uint8 with the filter byte."""
    h, n = raw.shape
    x = raw.astype(np.int16)
    a = np.zeros_like(x)
    a[:, bpp:] = x[:, :-bpp]
    b = np.zeros_like(x)
    b[1:] = x[:-1]
    if ftype == 0:
        pred = 0
    elif ftype == 1:
        pred = a
    elif ftype == 2:
        pred = b
    elif ftype == 3:
        pred = (a + b) >> 1
    else:
        c = np.zeros_like(x)
        c[1:, bpp:] = x[:-1, :-bpp]
        pred = _paeth(a, b, c)
    out = np.empty((h, n + 1), np.uint8)
    out[:, 0] = ftype
    out[:, 1:] = ((x - pred) & 0xFF).astype(np.uint8)
    return out


def write_png(path, image, level: int = 2, filter: str = "sub") -> int:
    """Write ``image`` as a PNG atomically (temp file in the same folder, then rename).

    image: (H, W) grey, (H, W, 2) grey+alpha, (H, W, 3) RGB or (H, W, 4) RGBA; uint8 (8-bit)
    or uint16 (16-bit, e.g. BOP depth: (H, W) uint16, depth_mm / depth_scale).
    level: zlib level 0-9 (default 2: ~5x faster than 6, files ~15 % larger).
    filter: 'none', 'sub' (default: the smallest files of the fast ones on depth and RGB),
    'up', 'average' or 'paeth', applied to every row.
    Returns the number of bytes written. Raises PngError for another dtype or shape.
    """
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise PngError(f"{path}: write_png needs uint8 or uint16, got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    nch = 1 if img.ndim == 2 else (img.shape[2] if img.ndim == 3 else 0)
    if nch not in COLOR_TYPES or img.shape[0] == 0 or img.shape[1] == 0:
        raise PngError(f"{path}: write_png needs a non-empty (H, W) or (H, W, 2|3|4) array, got shape {img.shape}")
    if filter not in FILTERS:
        raise PngError(f"{path}: filter must be one of {sorted(FILTERS)}, got {filter!r}")
    h, w = img.shape[:2]
    depth = 8 * img.dtype.itemsize
    big = np.ascontiguousarray(img, img.dtype.newbyteorder(">") if depth == 16 else np.uint8)
    raw = big.view(np.uint8).reshape(h, -1)
    lines = _encode(raw, nch * img.dtype.itemsize, FILTERS[filter])
    ihdr = struct.pack(">IIBBBBB", w, h, depth, COLOR_TYPES[nch], 0, 0, 0)
    data = (SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(lines.tobytes(), int(level)))
            + _chunk(b"IEND", b""))
    atomic_write_bytes(path, data)
    return len(data)


def _unfilter(lines: np.ndarray, bpp: int, path) -> np.ndarray:
    """Undo PNG filtering. lines: (h, 1 + row_bytes) uint8. Returns (h, row_bytes) uint8."""
    ftypes = lines[:, 0]
    f = lines[:, 1:]
    h, n = f.shape
    if ftypes.max(initial=0) > 4:
        r = int(np.argmax(ftypes > 4))
        raise PngError(f"{path}: row {r} has unknown filter type {int(ftypes[r])}")
    out = np.empty((h, n), np.uint8)
    if not np.any(ftypes >= 3):
        # none / sub / up: each row is a cumulative sum or a sum with the row above.
        prev = np.zeros(n, np.uint8)
        for r in range(h):
            t = ftypes[r]
            if t == 0:
                row = f[r]
            elif t == 1:
                row = np.cumsum(f[r].reshape(-1, bpp), axis=0, dtype=np.uint8).reshape(-1)
            else:
                row = f[r] + prev
            out[r] = row
            prev = out[r]
        return out
    # Any average / Paeth row: sweep anti-diagonals of pixels (row + col = d). Every predictor
    # depends only on the left, upper and upper-left pixels, which lie on earlier diagonals.
    wpx = n // bpp
    x = np.zeros((h + 1, wpx + 1, bpp), np.int16)   # padded with a zero row and column
    fp = f.reshape(h, wpx, bpp).astype(np.int16)
    ft = ftypes.astype(np.int16)
    for d in range(h + wpx - 1):
        r = np.arange(max(0, d - wpx + 1), min(h - 1, d) + 1)
        c = d - r
        a, b, ul = x[r + 1, c], x[r, c + 1], x[r, c]
        t = ft[r][:, None]
        pred = np.where(t == 1, a, np.where(t == 2, b, np.where(t == 3, (a + b) >> 1, _paeth(a, b, ul))))
        pred = np.where(t == 0, 0, pred)
        x[r + 1, c + 1] = (fp[r, c] + pred) & 0xFF
    return x[1:, 1:].reshape(h, n).astype(np.uint8)


def read_png(path) -> np.ndarray:
    """Read a non-interlaced 8- or 16-bit grey, grey+alpha, RGB or RGBA PNG.

    Returns (H, W) for grey, else (H, W, C) with C = 2, 3 or 4; uint8 for 8-bit files, uint16
    (native byte order) for 16-bit files. Checks every chunk's CRC. Raises PngError naming the
    file and the problem (not a PNG, truncated, palette, bit depth < 8, interlaced, bad CRC).
    """
    with open(path, "rb") as fh:
        buf = fh.read()
    if not buf.startswith(SIGNATURE):
        raise PngError(f"{path}: not a PNG file (bad signature)")
    pos, ihdr, idat = len(SIGNATURE), None, []
    while True:
        if pos + 12 > len(buf):
            raise PngError(f"{path}: truncated file (no IEND chunk)")
        n, kind = struct.unpack_from(">I4s", buf, pos)
        data = buf[pos + 8: pos + 8 + n]
        if len(data) != n or pos + 12 + n > len(buf):
            raise PngError(f"{path}: truncated file (chunk {kind!r} is cut short)")
        (crc,) = struct.unpack_from(">I", buf, pos + 8 + n)
        if zlib.crc32(kind + data) & 0xFFFFFFFF != crc:
            raise PngError(f"{path}: chunk {kind.decode('latin-1')} fails its CRC check (corrupt file)")
        pos += 12 + n
        if kind == b"IHDR":
            if n != 13:
                raise PngError(f"{path}: IHDR chunk holds {n} bytes, expected 13 (corrupt file)")
            ihdr = struct.unpack(">IIBBBBB", data)
        elif kind == b"IDAT":
            idat.append(data)
        elif kind == b"IEND":
            break
        elif kind == b"PLTE" and ihdr is not None and ihdr[3] == 3:
            raise PngError(f"{path}: palette PNGs are not supported (expected grey, grey+alpha, RGB or RGBA)")
        elif not (kind[0] & 0x20) and kind != b"PLTE":
            raise PngError(f"{path}: unknown critical chunk {kind.decode('latin-1')}")
    if ihdr is None:
        raise PngError(f"{path}: no IHDR chunk")
    w, h, depth, ctype, comp, filt, interlace = ihdr
    if w == 0 or h == 0:
        raise PngError(f"{path}: image size {w}x{h} is empty (corrupt file)")
    if ctype not in CHANNELS:
        what = "palette PNGs are" if ctype == 3 else f"colour type {ctype} is"
        raise PngError(f"{path}: {what} not supported (expected grey, grey+alpha, RGB or RGBA)")
    if depth not in (8, 16):
        raise PngError(f"{path}: bit depth {depth} is not supported (expected 8 or 16)")
    if interlace != 0:
        raise PngError(f"{path}: interlaced (Adam7) PNGs are not supported")
    if comp != 0 or filt != 0:
        raise PngError(f"{path}: unknown compression/filter method {comp}/{filt}")
    nch, nbytes = CHANNELS[ctype], depth // 8
    row = w * nch * nbytes
    packed, need = b"".join(idat), h * (row + 1)
    if need > 1100 * len(packed) + 64:   # zlib inflates at most ~1032x
        raise PngError(f"{path}: a {w}x{h} image needs {need} bytes of data, more than its {len(packed)} "
                       f"compressed bytes can hold (corrupt header)")
    z = zlib.decompressobj()
    try:   # at most one byte more than the image needs: data that inflates further is not inflated
        raw = z.decompress(packed, need + 1)
    except zlib.error as exc:
        raise PngError(f"{path}: image data does not decompress ({exc})") from exc
    if not z.eof and len(raw) <= need:
        raise PngError(f"{path}: image data is a truncated zlib stream (corrupt file)")
    if len(raw) < need:
        raise PngError(f"{path}: image data holds {len(raw)} bytes, expected {need}")
    lines = np.frombuffer(raw, np.uint8, need).reshape(h, row + 1)
    px = _unfilter(lines, nch * nbytes, path)
    if depth == 16:
        img = px.view(">u2").astype(np.uint16)
    else:
        img = px
    img = img.reshape(h, w, nch)
    return img[:, :, 0].copy() if nch == 1 else img.copy()
