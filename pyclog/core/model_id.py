"""The model identity of a run: which contact law computed it, stored with every run.

A scene's text names every setting a user chooses (materials, step, normal_force, sliding, ...), and
the store keeps it with each run. What the text cannot say is which version of pyclog's force law
the code implemented when the run was made: a scene written before the sliding rule was fixed reads
the same today (numerics.sliding is omitted at its default), yet its runs were computed under
another law. The model identity closes that gap:

    "hertz-mindlin-<LAW_VERSION>/<numerics.sliding>"      for example "hertz-mindlin-2/elastic_cap"

(the forms of the terms registered with identity=True in pyclog.core.law.TERMS, in their order; the
tangential spring, numerics.tangential_spring, is named only when it is not the default "total", as in
"hertz-mindlin-2/elastic_cap/incremental", so that every run stored before the option existed, all
computed with the total spring, keeps the identity it was stored with; the damping map is named only
when it is "step", as in "hertz-mindlin-2/step/elastic_cap" (the terms in their order): the paper's and the calibrated map keep
the identity their runs were stored with).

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
    from pyclog.core.law import TERMS

    forms = []
    for t in TERMS:
        form = str(scene.get(f"numerics.{t.option}", t.choices[0])) if t.option else ""
        if form in t.identity_forms or (t.identity and (t.identity_at_default or form != t.choices[0])):
            forms.append(form)
    return "/".join([f"hertz-mindlin-{LAW_VERSION}", *forms])


def describe(model: str) -> str:
    """A model identity as a user reads it (the unknown one spelled out)."""
    return repr(model) if model != UNKNOWN else "unknown (stored before pyclog recorded the model)"
