"""Fuzz targets of the binary image and mesh readers: PLY, EXR (the Blender-safe reader and the
host's view-file reader) and PNG; each with its seeds (files the project's writers make), its
edits and the check of a file that reads. See ``tests/_fuzz.py``."""
from __future__ import annotations

import struct
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

from _fuzz import _POS, BYTE_EDIT, Target, apply_bytes, bytes_target, tetra


def ply_seeds() -> list[bytes]:
    from gen.formats.ply import write_ply

    v, f, c = tetra()
    with tempfile.TemporaryDirectory() as d:
        write_ply(Path(d) / "a.ply", v, f, c)
        write_ply(Path(d) / "b.ply", v, f)
        binary = [(Path(d) / n).read_bytes() for n in ("a.ply", "b.ply")]
    head = ["ply", "format ascii 1.0", "comment seed", f"element vertex {len(v)}", "property float x",
            "property float y", "property float z", "property uchar red", "property uchar green",
            "property uchar blue", f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    rows = [" ".join(f"{x:g}" for x in p) + " " + " ".join(str(int(k)) for k in col) for p, col in zip(v, c)]
    rows += ["3 " + " ".join(str(int(i)) for i in t) for t in f] + ["4 0 1 2 3"]
    ascii_ = "\n".join(head).replace(f"element face {len(f)}", f"element face {len(f) + 1}") + "\n" + "\n".join(rows)
    return binary + [(ascii_ + "\n").encode()]


PLY_TOKENS = ["ply", "format", "ascii", "binary_little_endian", "binary_big_endian", "element", "property", "list",
              "vertex", "face", "x", "y", "z", "red", "uchar", "int", "float", "double", "char", "ushort", "uint",
              "0", "1", "3", "-1", "4294967296", "1000000000000", "\u00b2", "end_header", "comment", ""]


def ply_target() -> Target:
    """PLY: byte edits plus header-token edits (counts, types, formats, names)."""
    token_edit = st.tuples(st.just("token"), _POS, st.sampled_from(PLY_TOKENS))
    edits = st.lists(st.one_of(BYTE_EDIT, token_edit), min_size=1, max_size=4)

    def make(seed, e):
        b = seed
        for ed in e:
            if ed[0] != "token":
                b = apply_bytes(b, [ed])
                continue
            end = b.find(b"end_header")
            if end < 0:
                continue
            toks = b[:end].split(b" ")
            i = ed[1] % len(toks)
            # keep the token's line breaks, change its word
            t = toks[i]
            lead, word, trail = t[: len(t) - len(t.lstrip(b"\n"))], t.strip(b"\n"), t[len(t.rstrip(b"\n")):]
            if b"\n" in word:
                word, rest = word.split(b"\n", 1)
                trail = b"\n" + rest + trail
            toks[i] = lead + ed[2].encode("latin-1") + trail
            b = b" ".join(toks) + b[end:]
        return b

    def check(m, path):
        v, f, c = m["vertices"], m["faces"], m["colors"]
        assert v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3, v.shape
        assert f.dtype == np.int64 and f.ndim == 2 and f.shape[1] == 3, f.shape
        assert not len(f) or (f.min() >= 0 and f.max() < len(v))
        assert c is None or (c.dtype == np.float32 and c.shape == v.shape and c.min() >= 0 and c.max() <= 1)

    from gen.formats.ply import read_ply
    return Target("ply", ply_seeds, read_ply, check, "mesh.ply", edits=edits, make=make, ci_examples=1000)


def _view_layers(h=5, w=6, seed=0):
    rng = np.random.default_rng(seed)
    rgba = rng.random((h, w, 4)).astype(np.float32)
    rgba[..., 3] = 1.0
    rgba[0, 0, 3] = 0.0
    return {"rgba": rgba, "z": rng.uniform(300, 400, (h, w)).astype(np.float32),
            "xyz": rng.uniform(-30, 30, (h, w, 3)).astype(np.float32)}


def exr_seeds() -> list[bytes]:
    from gen.formats.exr import write_exr
    from gen.formats.viewfile import write_view

    with tempfile.TemporaryDirectory() as d:
        write_view(Path(d) / "a.exr", _view_layers(), (3, 2), (16, 12), 7)
        write_view(Path(d) / "b.exr", _view_layers(20, 3, 1), (0, 0), (8, 24), 3)   # two ZIP blocks
        ch = {"R": np.arange(12, dtype=np.float16).reshape(3, 4), "Z": np.ones((3, 4), np.float32),
              "id": np.arange(12, dtype=np.uint32).reshape(3, 4)}
        write_exr(Path(d) / "c.exr", ch, (4, 3), compression="NONE")
        return [(Path(d) / n).read_bytes() for n in ("a.exr", "b.exr", "c.exr")]


def exr_fields(buf: bytes) -> list[tuple[int, str]]:
    """(offset, struct format) of the header fields of a single-part EXR this project wrote: the
    flags, each attribute's size, box2i corners, channel types and sampling, the compression
    byte, the chunk offsets and each block's line and size. [] if it no longer parses."""
    out = [(4, "<I")]
    try:
        pos = 8
        while buf[pos] != 0:
            name_end = buf.index(b"\0", pos)
            typ_end = buf.index(b"\0", name_end + 1)
            typ = buf[name_end + 1:typ_end]
            size_at = typ_end + 1
            (size,) = struct.unpack_from("<i", buf, size_at)
            if size < 0:   # an edited size; the fields after it are not found
                break
            out.append((size_at, "<i"))
            val = size_at + 4
            if typ == b"box2i":
                out += [(val + 4 * i, "<i") for i in range(4)]
            elif typ == b"compression":
                out.append((val, "<B"))
            elif typ == b"chlist":
                p = val
                while buf[p] != 0:
                    p = buf.index(b"\0", p) + 1
                    out += [(p, "<i"), (p + 8, "<i"), (p + 12, "<i")]
                    p += 16
            pos = val + size
        pos += 1
        first = struct.unpack_from("<Q", buf, pos)[0]
        n = min((first - pos) // 8, (len(buf) - pos) // 8, 64)   # an edited first offset can be anything
        for i in range(n):
            out.append((pos + 8 * i, "<Q"))
            off = struct.unpack_from("<Q", buf, pos + 8 * i)[0]
            out += [(off, "<i"), (off + 4, "<i")]
    except (IndexError, ValueError, struct.error):
        pass
    return [(o, f) for o, f in out if o + struct.calcsize(f) <= len(buf)]


def exr_target() -> Target:
    from gen.formats.exr import read_exr

    def check(res, path):
        header, channels = res
        x0, y0, x1, y1 = header["dataWindow"]
        for name, a in channels.items():
            assert a.shape == (y1 - y0 + 1, x1 - x0 + 1), (name, a.shape, header["dataWindow"])
            assert a.dtype in (np.uint32, np.float16, np.float32), a.dtype
    return bytes_target(exr_fields, name="exr", seeds=exr_seeds, read=read_exr, check=check, filename="000007.exr",
                        ci_examples=1000)


def view_target() -> Target:
    """The host's view-file reader (OpenEXR library, then the view-file contract)."""
    from gen.formats.viewfile import read_view

    def check(v, path):
        W, H = v["size"]
        assert v["rgb"].shape == (H, W, 3) and v["rgb"].dtype == np.float32
        assert v["depth"].shape == (H, W) and v["depth"].dtype == np.float32
        assert v["xyz"].shape == (H, W, 3) and v["mask"].shape == (H, W) and v["mask"].dtype == bool
        assert np.isfinite(v["rgb"]).all() and np.isfinite(v["depth"]).all()
    return bytes_target(exr_fields, name="view", seeds=lambda: exr_seeds()[:2], read=read_view, check=check,
                        filename="000007.exr", ci_examples=400)


def png_seeds() -> list[bytes]:
    from gen.formats.png import write_png

    rng = np.random.default_rng(0)
    out = []
    with tempfile.TemporaryDirectory() as d:
        for i, (img, flt) in enumerate([(rng.integers(0, 255, (4, 5, 3), dtype=np.uint8), "sub"),
                                        (rng.integers(0, 65535, (3, 4), dtype=np.uint16), "paeth"),
                                        (rng.integers(0, 255, (2, 3, 4), dtype=np.uint8), "average")]):
            write_png(Path(d) / f"{i}.png", img, filter=flt)
            out.append((Path(d) / f"{i}.png").read_bytes())
    return out


def png_fields(buf: bytes) -> list[tuple[int, str]]:
    """The IHDR fields (width, height, depth, colour type, methods) and each chunk's length."""
    out, pos = [(16, ">I"), (20, ">I"), (24, ">B"), (25, ">B"), (26, ">B"), (27, ">B"), (28, ">B")], 8
    while pos + 8 <= len(buf):
        out.append((pos, ">I"))
        pos += 12 + struct.unpack_from(">I", buf, pos)[0]
    return [(o, f) for o, f in out if o + struct.calcsize(f) <= len(buf)]


def png_target() -> Target:
    """PNG (the frames' rgb and depth): header fields are edited with their CRC fixed, so the
    edits reach the decoder."""
    import zlib

    from gen.formats.png import read_png

    base = bytes_target(png_fields, name="png", seeds=png_seeds, read=read_png, check=None, filename="000007.png")

    edit = base.make

    def make(seed, e):
        b = bytearray(edit(seed, e))
        pos = 8
        while pos + 12 <= len(b):      # fix the CRCs, so not every edit stops at the CRC check
            n = struct.unpack_from(">I", b, pos)[0]
            if pos + 12 + n > len(b):
                break
            b[pos + 8 + n:pos + 12 + n] = struct.pack(">I", zlib.crc32(bytes(b[pos + 4:pos + 8 + n])) & 0xFFFFFFFF)
            pos += 12 + n
        return bytes(b)

    def check(img, path):
        assert img.dtype in (np.uint8, np.uint16) and img.ndim in (2, 3)
        assert img.ndim == 2 or img.shape[2] in (2, 3, 4)
    base.make, base.check, base.ci_examples = make, check, 800
    return base
