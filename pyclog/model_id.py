"""The model identity of a run: which contact law computed it, stored with every run.

A scene's text names every setting a user chooses (materials, step, normal_force, sliding, ...), and
the store keeps it with each run. What the text cannot say is which version of pyclog's force law
the code implemented when the run was made: a scene written before the sliding rule was fixed reads
the same today (numerics.sliding is omitted at its default), yet its runs were computed under
another law. The model identity closes that gap:

    "hertz-mindlin-<LAW_VERSION>/<numerics.sliding>"      for example "hertz-mindlin-2/elastic_cap"

LAW_VERSION counts the changes of the contact law that change results (not refactorings that keep
them bitwise): 1, the law up to the fix of the capped spring (a capped contact kept
u_t = -(F_t + gamma_t v_t) / k_t, so friction could push a sliding grain); 2, the sliding rules of
docs/model-sliding.md (elastic_cap, yade). The sliding rule is part of the identity because it is
the physics choice that the law version introduced, and it makes a refusal message say what differs.
An explicit version number rather than a digest of the kernel sources: a digest moves with every
comment or bitwise-neutral rewrite and would refuse resumes for nothing, and "a1b2c3 vs d4e5f6"
tells a user nothing. tests/test_model_id.py keeps the number honest: it records a digest of the
force-law sources and fails when they change, so whoever changes the law decides whether to bump
LAW_VERSION.

Runs stored before the identity existed read as UNKNOWN ("").
"""

from __future__ import annotations

LAW_VERSION = 2
UNKNOWN = ""  # a run stored before pyclog recorded the model


def model_identity(cfg) -> str:
    """The identity of the model that computes the runs of scene cfg (a HopperConfig)."""
    return model_of_scene(cfg.flat())


def model_of_scene(scene: dict) -> str:
    """The identity of the model this pyclog computes for a stored scene ({"section.key": value}, as a
    store keeps it; a scene stored before numerics.sliding existed has the default rule)."""
    return f"hertz-mindlin-{LAW_VERSION}/{scene.get('numerics.sliding', 'elastic_cap')}"


def describe(model: str) -> str:
    """A model identity as a user reads it (the unknown one spelled out)."""
    return repr(model) if model != UNKNOWN else "unknown (stored before pyclog recorded the model)"


# ---- refusing to mix models in one store ------------------------------------------------------------
def stale_runs(state) -> dict[str, tuple[str, str]]:
    """{run id: (stored model, the model this pyclog computes for the run's scene)} of the stored runs
    (a pyclog.store.State) that another model computed: the runs a new run would be mixed with."""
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


def check_models(path, state, options: str):
    """Refuse (pyclog.store.StoreMismatch, before any work) a store holding runs of another model."""
    message = refusal(path, stale_runs(state), options)
    if message:
        from .store import StoreMismatch

        raise StoreMismatch(message)


RUN_OPTIONS = ("--replace or --keep-both to add this model's runs beside them anyway (each run keeps its model "
               "column; a seed stored for this scene is then overwritten, or kept beside the new run)")
CAMPAIGN_OPTIONS = ("--replace to run those runs again under this model (each replaces its stored run), or "
                    "--keep-both to keep them and add this model's runs beside them (each run keeps its model column)")
