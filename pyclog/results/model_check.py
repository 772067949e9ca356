"""Stores that would mix two contact models are refused: the runs a store holds under another model
identity (pyclog.core.model_id) than this pyclog computes for their scenes, and the message that refuses
them (raised by pyclog.results.store.check_models)."""

from __future__ import annotations

from pyclog.core.model_id import UNKNOWN, describe, model_of_scene


def stale_runs(state) -> dict[str, tuple[str, str]]:
    """{run id: (stored model, the model this pyclog computes for the run's scene)} of the stored runs
    (a pyclog.results.store.State) that another model computed: the runs a new run would be mixed with."""
    expected = [model_of_scene(c.scene) for c in state.configs]
    out = {}
    for rid, row in state.runs.items():
        stored = row.get("model") or UNKNOWN
        if stored != expected[row["config"]]:
            out[rid] = (stored, expected[row["config"]])
    return out


def refusal(path, stale: dict[str, tuple[str, str]], options: str) -> str | None:
    """The message refusing to add runs to the store at path that holds stale runs (None if none).
    options: what the command offers instead of a new output."""
    if not stale:
        return None
    pairs: dict[tuple[str, str], int] = {}
    for pair in stale.values():
        pairs[pair] = pairs.get(pair, 0) + 1
    (old, new), n = max(pairs.items(), key=lambda kv: kv[1])
    more = f" (and {len(stale) - n} more under {len(pairs) - 1} other model(s))" if len(pairs) > 1 else ""
    first = sorted(stale)[0]
    return (f"--out {path} holds {n} run(s) computed under the model {describe(old)}{more}, for example {first}; "
            f"this pyclog computes the same scenes under the model {new!r}. Runs of two contact models are not "
            f"mixed in one store (an analysis would pool them). Nothing was changed. Give a new --out (the store "
            f"stays as it is), or {options}")


RUN_OPTIONS = ("--replace or --keep-both to add this model's runs beside them anyway (each run keeps its model "
               "column; a seed stored for this scene is then overwritten, or kept beside the new run)")
CAMPAIGN_OPTIONS = ("--replace to run those runs again under this model (each replaces its stored run), or "
                    "--keep-both to keep them and add this model's runs beside them (each run keeps its model column)")
