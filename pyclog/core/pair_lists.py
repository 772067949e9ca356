"""The host's view of the half neighbour lists: each contact's history kept once, by its grain of smaller id.

On the device a neighbour-list set holds, per grain (in memory-slot order), the full list of its
neighbours sorted by id (count, index: slots), the split `lower` (the entries before it have a smaller id
than the grain: "lower"), the grain's block of contacts `offset` for its upper entries, and for each
lower entry the contact number of the pair in the partner's block (`pair`); the history of contact c
is `shear[c]` (clkernels/common.h). The read-backs and checkpoints speak of one history row per full
list entry, as if both grains kept their own copy: the partner's copy is the owner's mirrored (u_t
and each added term's history change sign; the Coulomb mode in u_t's w does not), which is what the
law gives a grain that evaluates the pair from its side (hertz_mindlin() is exactly antisymmetric).

expand() turns the device's set into those rows, pack() the rows back into a set (restore_state).
"""

from __future__ import annotations

import numpy as np


def mirrored(history: np.ndarray) -> np.ndarray:
    """History rows (..., width, width a multiple of 4) as the partner sees them: each real4's xyz negated."""
    out = np.array(history, copy=True)
    view = out.reshape(*out.shape[:-1], out.shape[-1] // 4, 4)
    view[..., :3] = -view[..., :3]
    return out


def expand(count, half, offset, index, pair, shear, listed, partner_active) -> np.ndarray:
    """(N, cap, width) history per full-list entry (slot order) from a set's arrays: count, half,
    offset (N,), index, pair (N, cap), shear (contacts, width); listed (N, cap): the entries to fill
    (inside each count, of active grains); partner_active (N,) by slot. Entries whose partner is not
    active read 0 (the device skips them and forgets them at the next step or build)."""
    n, cap = index.shape
    width = shear.shape[1]
    out = np.zeros((n, cap, width), shear.dtype)
    k = np.arange(cap)[None, :]
    upper = listed & (k >= half[:, None])
    lower = listed & (k < half[:, None])
    c_up = (offset[:, None] - half[:, None] + k)[upper]
    out[upper] = shear[c_up]
    c_low = pair[lower]
    ok = c_low >= 0
    rows = np.zeros((lower.sum(), width), shear.dtype)
    rows[ok] = mirrored(shear[c_low[ok]])
    out[lower] = rows
    out[listed & ~partner_active[np.where(listed, index, 0)]] = 0
    return out


def pack(count, index, ids, history):
    """A set's (half, offset, pair, shear) from per-entry rows, all in slot order: count (N,), index
    (N, cap) slots, ids (N,) the grain id of each slot, history (N, cap, width). The owner's row of each
    pair is kept (the partner's is its mirror); blocks are packed in slot order."""
    n, cap = index.shape
    k = np.arange(cap)[None, :]
    listed = k < count[:, None]
    partner_id = np.where(listed, ids[np.where(listed, index, 0)], -1)
    lower = listed & (partner_id < ids[:, None])
    half = lower.sum(1).astype(np.int32)
    up = (count - half).astype(np.int64)
    offset = np.concatenate([[0], np.cumsum(up)[:-1]]).astype(np.int64)
    upper = listed & ~lower
    c = offset[:, None] - half[:, None] + k  # contact number of each upper entry
    shear = history[upper]  # row-major: grain by grain, entry by entry, as c runs
    # each lower entry (i, j): the contact of j's upper entry of i, found by the key (j, i) in slots
    owner = np.repeat(np.arange(n), cap).reshape(n, cap)
    keys_up = (owner[upper].astype(np.int64) * n + index[upper])
    order = np.argsort(keys_up, kind="stable")
    keys_low = index[lower].astype(np.int64) * n + owner[lower]
    at = np.searchsorted(keys_up[order], keys_low)
    at = np.minimum(at, max(len(order) - 1, 0))
    found = (len(order) > 0) & (keys_up[order][at] == keys_low) if len(order) else np.zeros(len(keys_low), bool)
    pair = np.full((n, cap), -1, np.int32)
    pair[lower] = np.where(found, c[upper][order][at] if len(order) else -1, -1)
    return half, offset.astype(np.int32), pair, np.ascontiguousarray(shear)
