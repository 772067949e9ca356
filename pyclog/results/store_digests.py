"""Configuration digests of stores written before the seed left the digest, renewed on reading.

Until then a configuration's digest (the first part of its run ids) was made from its scene text with
protocol.seed as written, so a scene file saying seed = 3 and the same scene run with --seed 3 gave two
configurations and two ids for one run. The digest now writes the seed at its default
(pyclog.hopper.config.scene_digest_text). A configuration whose scene said seed = 1 has the same digest
under both rules; one that said another seed gets its digest renewed here, its runs renamed
(<old digest>-seed... -> <new digest>-seed...), and two configurations that now share a digest merged
(a seed stored under both keeps both copies, the second as <id>.2, as --keep-both would). The Writer
rewrites such a store in the current layout at its first new commit, as it does the older layouts.
A checkpoint of a batch interrupted under the earlier rule names the earlier digest: that batch runs
again from its start (no run is lost, none is counted twice).
"""

from __future__ import annotations

from pyclog.results.store_schema import State, scene_text_digest


def digest_is_known(scene_toml: str, digest: str) -> bool:
    """digest is the scene text's digest under the current rule or the earlier one (seed kept)."""
    return digest in (scene_text_digest(scene_toml), scene_text_digest(scene_toml, seed_kept=True))


def renew_digests(state: State) -> bool:
    """Bring every configuration of state to the current digest rule, in place; True if any moved."""
    old = [c.digest for c in state.configs]
    new = [scene_text_digest(c.scene_toml) for c in state.configs]
    if old == new:
        return False
    first: dict[str, int] = {}  # digest -> index of the configuration kept for it
    index, kept = [], []  # old configuration index -> new; the configurations kept
    for c, digest in zip(state.configs, new, strict=True):
        c.digest = digest
        if digest not in first:
            first[digest] = len(kept)
            kept.append(c)
        index.append(first[digest])
    runs: dict[str, dict] = {}
    for rid, row in state.runs.items():
        k = row["config"]
        if rid.startswith(old[k] + "-"):
            rid = new[k] + rid[len(old[k]):]
        if rid in runs:  # the same seed stored under both configurations: both kept
            copy = 2
            while f"{rid}.{copy}" in runs or f"{rid}.{copy}" in state.runs:
                copy += 1
            rid = f"{rid}.{copy}"
        row["run_id"], row["config"] = rid, index[k]
        runs[rid] = row
    state.configs, state.runs = kept, runs
    return True
