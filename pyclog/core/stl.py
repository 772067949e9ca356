"""Reading STL files, binary and ASCII, into a triangle soup.

An STL file holds facets, each a stored normal and three vertices; the units are whatever the
exporting program used (STL has no unit field), so the caller states them (pyclog.core.mesh.UNITS).
A binary file is recognised by its size (84 + 50 bytes a facet), whatever its first bytes say: many
binary exporters start the 80-byte header with the word "solid" too.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from pyclog.errors import ParameterError


def read_stl(path) -> tuple[np.ndarray, np.ndarray]:
    """(corners (T, 3, 3), stored normals (T, 3)) of the facets of the STL file at path, in the file's units.

    A missing or unreadable file, or one that is neither a binary nor an ASCII STL, is a ParameterError
    naming the path."""
    p = Path(path)
    if not p.is_file():
        raise ParameterError("mesh file", str(p), "not found (give the path of a binary or ASCII STL file)")
    data = p.read_bytes()
    if len(data) >= 84:
        (count,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * count and count > 0:
            rec = np.frombuffer(data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")]),
                                count=count, offset=84)
            return rec["v"].astype(float), rec["n"].astype(float)
    return _read_ascii(p, data)


def _read_ascii(p: Path, data: bytes):
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise ParameterError("mesh file", str(p), "is neither a binary STL (84 + 50 bytes a facet) nor ASCII text") from None
    words = text.split()
    if not words or words[0].lower() != "solid":
        raise ParameterError("mesh file", str(p), "is not an STL file (an ASCII STL starts with 'solid')")
    normals, corners = [], []
    k, n = 0, len(words)
    try:
        while k < n:
            w = words[k].lower()
            if w == "facet":  # facet normal nx ny nz
                normals.append([float(x) for x in words[k + 2:k + 5]])
                corners.append([])
                k += 5
            elif w == "vertex":
                corners[-1].append([float(x) for x in words[k + 1:k + 4]])
                k += 4
            else:
                k += 1
    except (ValueError, IndexError):
        raise ParameterError("mesh file", str(p), f"has a malformed facet near facet {len(normals)}") from None
    if not corners:
        raise ParameterError("mesh file", str(p), "holds no facets")
    bad = [i for i, c in enumerate(corners) if len(c) != 3]
    if bad:
        raise ParameterError("mesh file", str(p), f"facet {bad[0]} has {len(corners[bad[0]])} vertices, not 3")
    return np.array(corners, float), np.array(normals, float)


def write_stl(path, corners, binary: bool = True):
    """Write facets (T, 3, 3) as an STL file (normals from the winding); for tests and examples."""
    corners = np.asarray(corners, float)
    nrm = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
    p = Path(path)
    if binary:
        rec = np.zeros(len(corners), dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")]))
        rec["n"], rec["v"] = nrm, corners
        p.write_bytes(b"pyclog".ljust(80, b" ") + struct.pack("<I", len(corners)) + rec.tobytes())
        return p
    lines = ["solid pyclog"]
    for n, c in zip(nrm, corners, strict=True):
        lines += ["facet normal " + " ".join(repr(float(a)) for a in n), " outer loop"]
        lines += ["  vertex " + " ".join(repr(float(a)) for a in v) for v in c]
        lines += [" endloop", "endfacet"]
    lines.append("endsolid pyclog")
    p.write_text("\n".join(lines) + "\n")
    return p
