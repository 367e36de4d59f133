"""A small, dependency-free reader and writer for scanline OpenEXR files.

Blender-safe: imports only numpy and the standard library, so the renderer can
write the project's view files from inside Blender's own Python (which has no
OpenEXR module). The host reads view files through :mod:`gen.formats.viewfile`,
which uses this reader and validates the files against the view-file contract;
tests check this reader and writer against the OpenEXR library bit for bit.

Supported: single-part and multi-part scanline images (Blender 5 writes
multilayer EXR as one part per pass; the parts' channels are merged), pixel types UINT, HALF and FLOAT, and the
lossless compressions NONE, RLE, ZIPS and ZIP (read) / NONE and ZIP (write).
Anything else (tiled or deep images, lossy codecs) raises ExrError naming the
file and the feature. The writer writes single-part files only.
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

from ..errors import FormatError

from .fileio import atomic_write_bytes

MAGIC = 20000630
PIXEL_TYPES = {0: ("UINT", np.dtype("<u4")), 1: ("HALF", np.dtype("<f2")), 2: ("FLOAT", np.dtype("<f4"))}
TYPE_CODES = {"UINT": 0, "HALF": 1, "FLOAT": 2}
COMPRESSIONS = {0: "NONE", 1: "RLE", 2: "ZIPS", 3: "ZIP", 4: "PIZ", 5: "PXR24", 6: "B44", 7: "B44A",
                8: "DWAA", 9: "DWAB"}
LINES_PER_BLOCK = {"NONE": 1, "RLE": 1, "ZIPS": 1, "ZIP": 16}


class ExrError(FormatError):
    """A file that is not an EXR this module can read, or a bad request to write one."""


# --------------------------------------------------------------------------- predictor + interleave
def _zip_encode(raw: bytes, level: int) -> bytes:
    b = np.frombuffer(raw, np.uint8)
    t = np.concatenate([b[0::2], b[1::2]])
    d = t.copy()
    d[1:] = (t[1:].astype(np.int16) - t[:-1].astype(np.int16) + 128).astype(np.uint8)
    return zlib.compress(d.tobytes(), level)


def _unpredict(d: np.ndarray) -> bytes:
    """Undo OpenEXR's byte predictor and even/odd byte split (shared by ZIP, ZIPS and RLE)."""
    s = d.astype(np.int64)
    s[1:] -= 128
    t = (np.cumsum(s) & 0xFF).astype(np.uint8)
    half = (t.size + 1) // 2
    out = np.empty_like(t)
    out[0::2] = t[:half]
    out[1::2] = t[half:]
    return out.tobytes()


def _zip_decode(data: bytes, expected: int, where: str = "ZIP block") -> bytes:
    z = zlib.decompressobj()
    try:   # at most expected + 1 bytes: a block that inflates further is refused, not inflated
        d = np.frombuffer(z.decompress(data, expected + 1), np.uint8)
    except zlib.error as exc:
        raise ExrError(f"{where} does not decompress ({exc})") from None
    if not z.eof and d.size <= expected:
        raise ExrError(f"{where} is a truncated zlib stream")
    if d.size != expected:
        raise ExrError(f"{where} decodes to {d.size}{'+' if d.size > expected else ''} bytes, expected {expected}")
    return _unpredict(d)


def _rle_decode(data: bytes, expected: int, where: str = "RLE block") -> bytes:
    out = bytearray()
    i, n = 0, len(data)
    while i < n and len(out) <= expected:
        c = struct.unpack_from("b", data, i)[0]
        i += 1
        if c < 0:
            out += data[i:i - c]
            i -= c
        else:
            out += data[i:i + 1] * (c + 1)
            i += 1
    t = np.frombuffer(bytes(out), np.uint8)
    if t.size != expected:
        raise ExrError(f"{where} decodes to {t.size}{'+' if t.size > expected else ''} bytes, expected {expected}")
    return _unpredict(t)


# --------------------------------------------------------------------------- header
def _read_cstr(buf: bytes, pos: int) -> tuple[str, int]:
    end = buf.find(b"\0", pos)
    if end < 0:
        raise ExrError("a name runs to the end of the data (no terminating NUL)")
    return buf[pos:end].decode("latin-1"), end + 1


_ATTR_SIZES = {"compression": 1, "box2i": 16, "float": 4, "int": 4}   # fixed-size attribute types
_REQUIRED = {"channels": "chlist", "compression": "compression", "dataWindow": "box2i", "displayWindow": "box2i"}


def _parse_header(buf: bytes, path) -> tuple[dict, int]:
    if len(buf) < 8 or struct.unpack_from("<i", buf, 0)[0] != MAGIC:
        raise ExrError(f"{path}: not an OpenEXR file (bad magic number)")
    flags = struct.unpack_from("<I", buf, 4)[0]
    if flags & 0x200:
        raise ExrError(f"{path}: tiled EXR files are not supported (expected scanline)")
    if flags & 0x800:
        raise ExrError(f"{path}: deep EXR files are not supported")
    pos = 8
    if flags & 0x1000:
        parts = []
        while pos < len(buf) and buf[pos] != 0:
            attrs, pos = _parse_attrs(buf, pos, path)
            parts.append(attrs)
        if pos >= len(buf) or not parts:
            raise ExrError(f"{path}: truncated header (the multi-part header list does not end)")
        return parts, pos + 1
    attrs, pos = _parse_attrs(buf, pos, path)
    return [attrs], pos


def _parse_attrs(buf: bytes, pos: int, path) -> tuple[dict, int]:
    attrs: dict = {}
    while True:
        if pos >= len(buf):
            raise ExrError(f"{path}: truncated header")
        if buf[pos] == 0:
            pos += 1
            break
        try:
            name, pos = _read_cstr(buf, pos)
            typ, pos = _read_cstr(buf, pos)
        except ExrError as exc:
            raise ExrError(f"{path}: truncated header ({exc})") from None
        size = struct.unpack_from("<i", buf, pos)[0] if pos + 4 <= len(buf) else -1
        if size < 0 or pos + 4 + size > len(buf) or _ATTR_SIZES.get(typ, size) != size:
            raise ExrError(f"{path}: header attribute {name!r} of type {typ!r} has a bad size "
                           f"({size} bytes at offset {pos} of a {len(buf)}-byte file); the file is corrupt")
        pos += 4
        val = buf[pos:pos + size]
        pos += size
        if _REQUIRED.get(name, typ) != typ:
            raise ExrError(f"{path}: header attribute {name!r} has type {typ!r}, expected {_REQUIRED[name]!r}")
        if typ == "chlist":
            chans, p = [], 0
            while p < len(val) and val[p] != 0:
                try:
                    cname, p = _read_cstr(val, p)
                except ExrError:
                    p = len(val)
                if p + 16 > len(val):
                    raise ExrError(f"{path}: channel list of attribute {name!r} is cut short; the file is corrupt")
                ptype, _plin, xs, ys = struct.unpack_from("<iB3xii", val, p)
                p += 16
                if ptype not in PIXEL_TYPES:
                    raise ExrError(f"{path}: channel {cname!r} has unknown pixel type {ptype}")
                if xs != 1 or ys != 1:
                    raise ExrError(f"{path}: channel {cname!r} is subsampled, which is not supported")
                chans.append((cname, PIXEL_TYPES[ptype][0]))
            if p >= len(val):
                raise ExrError(f"{path}: channel list of attribute {name!r} does not end; the file is corrupt")
            attrs[name] = chans
        elif typ == "compression":
            attrs[name] = COMPRESSIONS.get(val[0], f"unknown({val[0]})")
        elif typ == "box2i":
            attrs[name] = struct.unpack("<4i", val)
        elif typ == "string":
            attrs[name] = val.decode("utf-8", "replace")
        elif typ == "float":
            attrs[name] = struct.unpack("<f", val)[0]
        elif typ == "int":
            attrs[name] = struct.unpack("<i", val)[0]
        else:
            attrs[name] = val
    for req in ("channels", "compression", "dataWindow", "displayWindow"):
        if req not in attrs:
            raise ExrError(f"{path}: header lacks the required attribute {req!r}")
    return attrs, pos


def read_exr(path) -> tuple[dict, dict]:
    """Read a scanline EXR file.

    Returns (header, channels): header holds the parsed attributes (``dataWindow``
    and ``displayWindow`` as inclusive (xmin, ymin, xmax, ymax) pixel boxes,
    string attributes as str); channels maps each channel name to an (h, w) array
    of its stored dtype (uint32, float16 or float32) covering the data window.
    """
    with open(path, "rb") as fh:
        buf = fh.read()
    parts, pos = _parse_header(buf, path)
    multi = len(parts) > 1 or "chunkCount" in parts[0]
    tables = []
    for part in parts:
        comp = part["compression"]
        if comp not in LINES_PER_BLOCK:
            raise ExrError(f"{path}: compression {comp} is not supported (expected one of NONE, RLE, ZIPS, ZIP)")
        x0, y0, x1, y1 = part["dataWindow"]
        if x1 < x0 or y1 < y0:
            raise ExrError(f"{path}: data window {part['dataWindow']} is empty or inverted; the file is corrupt")
        n = part.get("chunkCount", (y1 - y0 + LINES_PER_BLOCK[comp]) // LINES_PER_BLOCK[comp])
        if part.get("type", "scanlineimage") not in ("scanlineimage",):
            raise ExrError(f"{path}: part type {part.get('type')!r} is not supported (expected scanlineimage)")
        if not isinstance(n, int) or n < 0 or pos + 8 * n > len(buf):
            raise ExrError(f"{path}: a chunk table of {n} entries at offset {pos} does not fit the "
                           f"{len(buf)}-byte file; the file is truncated or corrupt")
        tables.append(struct.unpack_from(f"<{n}Q", buf, pos))
        pos += 8 * n
    header = dict(parts[0])
    channels: dict = {}
    for i, (part, offsets) in enumerate(zip(parts, tables)):
        chans = _read_part(buf, part, offsets, path, 4 if multi else 0)
        prefix = part.get("name", "")
        for name, arr in chans.items():
            if multi and prefix and not name.startswith(prefix + "."):
                name = prefix + "." + name
            channels[name] = arr
    header["parts"] = [p.get("name", "") for p in parts]
    return header, channels


def _read_part(buf: bytes, header: dict, offsets, path, skip: int) -> dict:
    comp = header["compression"]
    if comp not in LINES_PER_BLOCK:
        raise ExrError(f"{path}: compression {comp} is not supported (expected one of NONE, RLE, ZIPS, ZIP)")
    x0, y0, x1, y1 = header["dataWindow"]
    w, h = x1 - x0 + 1, y1 - y0 + 1
    chans = header["channels"]
    if not chans:
        raise ExrError(f"{path}: the channel list is empty; the file holds no image")
    dtypes = [PIXEL_TYPES[TYPE_CODES[t]][1] for _, t in chans]
    row_bytes = [w * dt.itemsize for dt in dtypes]
    line_bytes = sum(row_bytes)
    lpb = LINES_PER_BLOCK[comp]
    if h * line_bytes > (1 if comp == "NONE" else 1100) * len(buf):   # zlib inflates at most ~1032x
        raise ExrError(f"{path}: data window {w}x{h} of {len(chans)} channels ({h * line_bytes} bytes) is "
                       f"more than the {len(buf)}-byte file can hold; the file is corrupt")
    out = [np.empty((h, w), dt) for dt in dtypes]
    filled = np.zeros(h, bool)
    for off in offsets:
        off += skip
        if off + 8 > len(buf):
            raise ExrError(f"{path}: truncated file (a scanline block lies past the end)")
        y, size = struct.unpack_from("<ii", buf, off)
        if not y0 <= y <= y1:
            raise ExrError(f"{path}: a block at offset {off} starts at line {y}, outside the data window "
                           f"{y0}..{y1}; the file is corrupt")
        nlines = min(lpb, y1 - y + 1)
        expected = nlines * line_bytes
        data = buf[off + 8: off + 8 + size]
        if size < 0 or len(data) != size:
            raise ExrError(f"{path}: truncated file (block at line {y} is cut short)")
        if size > expected or (size < expected and comp == "NONE"):
            raise ExrError(f"{path}: block at line {y} holds {size} bytes, expected "
                           f"{'' if comp == 'NONE' else 'at most '}{expected}; the file is corrupt")
        if size < expected:
            where = f"{path}: {comp} block at line {y}"
            data = _zip_decode(data, expected, where) if comp in ("ZIP", "ZIPS") else _rle_decode(data, expected, where)
        p = 0
        for j in range(nlines):
            r = y - y0 + j
            for c, dt in enumerate(dtypes):
                out[c][r] = np.frombuffer(data, dt, w, p)
                p += row_bytes[c]
        filled[y - y0:y - y0 + nlines] = True
    if not filled.all():
        raise ExrError(f"{path}: no block holds line {y0 + int(np.argmin(filled))} of the data window; the file "
                       f"is truncated or corrupt")
    return {name: arr for (name, _), arr in zip(chans, out)}


def _attr(name: str, typ: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<i", len(value)) + value


def write_exr(path, channels: dict, display_size: tuple[int, int], origin: tuple[int, int] = (0, 0),
              compression: str = "ZIP", level: int = 4, strings: dict | None = None) -> int:
    """Write a single-part scanline EXR atomically (temp file in the same folder, then rename).

    channels: name -> (h, w) array; float16 is stored as HALF, float32 as FLOAT,
    uint32 as UINT (any other dtype raises). All channels share one shape, the data
    window, placed at ``origin`` = (col, row) of its first pixel inside a display
    window of ``display_size`` = (width, height) pixels.
    compression: 'ZIP' (lossless, 16 lines a block) or 'NONE'. level: zlib level.
    strings: extra string attributes for the header (e.g. provenance).
    Returns the number of bytes written.
    """
    if compression not in ("ZIP", "NONE"):
        raise ExrError(f"write_exr: compression must be 'ZIP' or 'NONE', got {compression!r}")
    if not channels:
        raise ExrError("write_exr: no channels given")
    names = sorted(channels)
    arrays, types = [], []
    shape = None
    for n in names:
        a = np.asarray(channels[n])
        if a.ndim != 2:
            raise ExrError(f"write_exr: channel {n!r} must be 2-D (h, w), got shape {a.shape}")
        shape = a.shape if shape is None else shape
        if a.shape != shape:
            raise ExrError(f"write_exr: channel {n!r} has shape {a.shape}, expected {shape} like the others")
        for code, (tname, dt) in PIXEL_TYPES.items():
            if a.dtype == dt.newbyteorder("=") or a.dtype == dt:
                types.append(tname)
                arrays.append(np.ascontiguousarray(a, dt))
                break
        else:
            raise ExrError(f"write_exr: channel {n!r} has dtype {a.dtype}; expected float16, float32 or uint32")
    h, w = shape
    if h == 0 or w == 0:
        raise ExrError("write_exr: channels are empty (an EXR data window holds at least one pixel)")
    W, H = int(display_size[0]), int(display_size[1])
    x0, y0 = int(origin[0]), int(origin[1])
    chl = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", TYPE_CODES[t], 0, 1, 1)
                   for n, t in zip(names, types)) + b"\0"
    comp_code = {"NONE": 0, "ZIP": 3}[compression]
    hdr = [
        _attr("channels", "chlist", chl),
        _attr("compression", "compression", bytes([comp_code])),
        _attr("dataWindow", "box2i", struct.pack("<4i", x0, y0, x0 + w - 1, y0 + h - 1)),
        _attr("displayWindow", "box2i", struct.pack("<4i", 0, 0, W - 1, H - 1)),
        _attr("lineOrder", "lineOrder", b"\0"),
        _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
        _attr("screenWindowCenter", "v2f", struct.pack("<2f", 0.0, 0.0)),
        _attr("screenWindowWidth", "float", struct.pack("<f", 1.0)),
    ]
    for k, v in sorted((strings or {}).items()):
        hdr.append(_attr(k, "string", str(v).encode("utf-8")))
    long_names = any(len(n) > 31 for n in list(names) + list(strings or {}))
    head = struct.pack("<iI", MAGIC, 2 | (0x400 if long_names else 0)) + b"".join(hdr) + b"\0"
    lpb = LINES_PER_BLOCK[compression]
    nblocks = (h + lpb - 1) // lpb
    # Interleave: for each line, each channel's row. Build one (h, line_bytes) byte matrix.
    rows = np.concatenate([a.view(np.uint8).reshape(h, -1) for a in arrays], axis=1)
    blocks = []
    for b in range(nblocks):
        raw = rows[b * lpb:(b + 1) * lpb].tobytes()
        data = raw
        if compression == "ZIP":
            z = _zip_encode(raw, level)
            if len(z) < len(raw):
                data = z
        blocks.append(struct.pack("<ii", y0 + b * lpb, len(data)) + data)
    table_start = len(head)
    offsets, pos = [], table_start + 8 * nblocks
    for blk in blocks:
        offsets.append(pos)
        pos += len(blk)
    payload = head + struct.pack(f"<{nblocks}Q", *offsets) + b"".join(blocks)
    atomic_write_bytes(path, payload)
    return len(payload)
