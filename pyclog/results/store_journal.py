"""The journal of a store (PATH.journal): append-only records of the runs committed since the base was
last written, each `b"PCJ1" | payload length | CRC-32 of the payload | CRC-32 of those 12 bytes | payload`
(u32 each, little-endian). Why a torn last record is a crash and anything else is damage: see
pyclog.results.store.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np

from pyclog.hopper.arch import ARCH_AXES, ARCH_FIELDS
from pyclog.results.store_files import StoreCorrupt, journal_path

MAGIC = b"PCJ1"
_HEAD = struct.Struct("<4sIII")  # magic, payload length, CRC-32 of the payload, CRC-32 of the 12 bytes before


def encode_record(header: dict, exits: list, arches: list = ()) -> bytes:
    """One journal record: the JSON header, then every run's exit times (raw little-endian float64),
    then the arch records in run order (the runs whose header has "arch": [grains, contacts, load]),
    each field of ARCH_FIELDS in turn as raw little-endian bytes, padded to 8 bytes."""
    head = json.dumps(header, allow_nan=True).encode()
    tail = b"".join(np.asarray(e, dtype="<f8").tobytes() for e in exits)
    tail += b"".join(a[name].tobytes() for a in arches for name in ARCH_FIELDS)
    tail += bytes(-len(tail) % 8)
    payload = struct.pack("<I", len(head)) + head + tail
    first = struct.pack("<4sII", MAGIC, len(payload), zlib.crc32(payload))
    return first + struct.pack("<I", zlib.crc32(first)) + payload


def _decode_payload(payload: bytes) -> dict:
    (n,) = struct.unpack_from("<I", payload)
    header = json.loads(payload[4:4 + n])
    pos = 4 + n
    for row in header.get("runs", []):
        m = row.pop("n_exits")
        row["exit_times_s"] = np.frombuffer(payload, "<f8", m, pos).astype(np.float64)
        pos += 8 * m
    for row in header.get("runs", []):  # records written before arches were stored have no "arch" key
        sizes = row.pop("arch", None)
        if sizes is None:
            row["arch"] = None
            continue
        arch = {}
        for name, (dtype, comps, axis, _, _) in ARCH_FIELDS.items():
            count = sizes[ARCH_AXES.index(axis)] * comps
            a = np.frombuffer(payload, dtype, count, pos)
            pos += a.nbytes
            arch[name] = (a.reshape(-1, 3) if comps == 3 else a).astype(dtype)  # a copy, writable
        row["arch"] = arch
    if len(payload) - pos >= 8:
        raise ValueError(f"{len(payload) - pos} bytes after the last run's data")
    return header


def read_journal(path: Path) -> tuple[list[dict], int]:
    """The whole records of a journal and the byte length they fill; a torn last record is left out."""
    jp = journal_path(path)
    try:
        data = jp.read_bytes()
    except FileNotFoundError:
        return [], 0
    out, pos = [], 0
    while pos < len(data):
        rest = len(data) - pos
        if rest < _HEAD.size or not any(data[pos:]):
            break  # a last record cut short (a partial write, or zeros after a power loss): never committed
        magic, length, crc, head_crc = _HEAD.unpack_from(data, pos)
        end = pos + _HEAD.size + length
        if magic != MAGIC or zlib.crc32(data[pos:pos + 12]) != head_crc:
            raise StoreCorrupt(f"{jp}: the head of record {len(out) + 1} (at byte {pos}) fails its checksum: the file "
                               "was damaged after it was written. Restore it from a copy; the runs in the records "
                               "before it are intact")
        if end > len(data):
            break  # the last record, cut short by a crash
        payload = data[pos + _HEAD.size:end]
        if zlib.crc32(payload) != crc:
            if not any(data[end:]):
                break  # the last record (only zeros after it), not wholly on disk when the machine stopped
            raise StoreCorrupt(f"{jp}: record {len(out) + 1} (bytes {pos}..{end}) fails its CRC-32 checksum: the "
                               "file was damaged after it was written. Restore it from a copy; the runs in the "
                               "records before it are intact")
        try:
            out.append(_decode_payload(payload))
        except (ValueError, struct.error, KeyError) as exc:
            raise StoreCorrupt(f"{jp}: record {len(out) + 1} passes its checksum but cannot be decoded ({exc})") from exc
        pos = end
    return out, pos
