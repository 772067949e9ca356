"""Each term of the contact law is one kernel function and one reference function of the same name and
parameters (pyclog.core.law, clkernels/hertz_mindlin.h), registered once; the kernels' build switches
are the reference's keyword arguments. The numbers the two give are compared elsewhere (test_contact_law,
test_contact_stability, test_features); here the structure that keeps them twins."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import numpy as np
import pytest

from pyclog.core import device, law, model_id
from pyclog.core.features import Features
from pyclog.core.materials import Material
from pyclog.core.scene import Scene
from pyclog.errors import ParameterError
from pyclog.hopper.config import SCHEMA, load_dict, schema_rows

TWINS = ("rolling_resistance", "hertz_normal", "viscous_damping", "mindlin_stiffness", "tangential_history", "spring_of_history",
         "history_of_spring", "mindlin_tangential", "saturated_shear", "hertz_mindlin")


def kernel_parameters(name: str) -> list[str]:
    src = (device.kernel_dir() / "hertz_mindlin.h").read_text()
    m = re.search(rf"INLINE \w+ {name}\(([^)]*)\)", src)
    assert m, f"no kernel function {name} in hertz_mindlin.h"
    return [p.split()[-1] for p in m.group(1).replace("\n", " ").split(",")]


@pytest.mark.parametrize("name", TWINS)
def test_kernel_and_reference_terms_are_twins(name):
    ref = getattr(law, name)
    positional = [p.name for p in inspect.signature(ref).parameters.values() if p.default is inspect.Parameter.empty]
    assert kernel_parameters(name) == positional


def test_every_registered_term_has_its_twin_and_its_option_on_the_scene():
    scene_fields = set(Scene.__dataclass_fields__)
    feature_fields = set(Features.__dataclass_fields__)
    for t in law.TERMS:
        assert t.reference is getattr(law, t.kernel)
        assert kernel_parameters(t.kernel)
        if t.option:
            assert t.option in scene_fields and Scene.__dataclass_fields__[t.option].default == t.choices[0]
        if t.switch:  # a Features field, or (an added term) a name in Features.terms
            assert (t.switch in feature_fields) != bool(t.site) and t.needed is not None


def test_a_form_outside_the_registered_choices_is_refused_by_name():
    for option, choices in law.options().items():
        with pytest.raises(ParameterError, match=rf"{option}.*must be one of"):
            Scene(positions=[[0, 0, 0]], radii=1e-3, **{option: "nosuch"})
        assert choices[0] == getattr(Scene(positions=[[0, 0, 0]], radii=1e-3), option)


def test_the_model_identity_names_the_registered_forms():
    assert model_id.model_of_scene({}) == f"hertz-mindlin-{model_id.LAW_VERSION}/elastic_cap"
    assert model_id.model_of_scene({"numerics.sliding": "yade"}).endswith("/yade")
    # the tangential spring is named only off its default, so runs stored before it keep their identity
    assert model_id.model_of_scene({"numerics.tangential_spring": "total"}) == model_id.model_of_scene({})
    for spring in ("incremental", "rescaled"):
        assert model_id.model_of_scene({"numerics.tangential_spring": spring}) == (
            f"hertz-mindlin-{model_id.LAW_VERSION}/elastic_cap/{spring}")


# ---- the added terms (rolling resistance, ...): each declares all it needs in law.TERMS -------------------
ADDED = [t.name for t in law.added_terms()]


def kernel_struct_fields(name: str) -> list[str]:
    src = (device.kernel_dir() / "hertz_mindlin.h").read_text()
    m = re.search(r"typedef struct \{([^}]*)\} " + name + ";", src)
    assert m, f"no struct {name} in hertz_mindlin.h"
    return [line.split(";")[0].split()[-1] for line in m.group(1).splitlines() if ";" in line]


def test_the_call_site_the_terms_are_handed_is_the_same_in_kernel_and_reference():
    assert kernel_struct_fields("ContactSite") == list(law.ContactSite._fields)
    assert kernel_parameters("contact_site") == list(law.ContactSite._fields)


@pytest.mark.parametrize("name", ADDED)
def test_every_added_term_has_its_kernel_hook_and_its_twin(name):
    t = law.term(name)
    src = (device.kernel_dir() / "hertz_mindlin.h").read_text()
    assert re.search(rf"INLINE TermResult {t.site}\(const ContactSite site, __global const real4 \*pair, "
                     rf"const real4 history\)", src), f"no kernel hook {t.site}"
    assert t.site_reference is getattr(law, t.site)
    assert list(inspect.signature(t.site_reference).parameters) == ["site", "columns", "history"]
    assert t.title and t.history_real4s in (0, 1) and t.columns and t.parameters  # TermResult holds one real4
    # the hook is called from the prelude's macros only: no kernel file outside hertz_mindlin.h names the term
    for f in device.KERNEL_FILES:
        if f != "hertz_mindlin.h":
            text = (device.kernel_dir() / f).read_text()
            assert t.define not in text and t.site not in text, (f, t.define)
    on, off = law.kernel_prelude((t.switch,)), law.kernel_prelude(())
    assert f"{t.site}(s_, (pair_) + 1, (old_)[1]); (hist_)[1] = " in on and t.site not in off
    assert f"#define HISTORY_REAL4S {1 + t.history_real4s}" in on and "#define HISTORY_REAL4S 1" in off
    built = device.program_source(Features(terms=(t.switch,)))
    assert f"#define {t.define} 1" in built and on in built
    assert f"#define {t.define} 0" in device.program_source(Features())


@pytest.mark.parametrize("name", ADDED)
def test_an_added_term_is_switched_by_its_declared_columns(name):
    t = law.term(name)
    materials = (Material(friction=0.5), Material("b", friction=0.3,
                                                  **{q.name: 0.5 * (q.lo + q.hi) for q in t.parameters}))
    one = Scene(positions=[[0, 0, 0]], radii=1e-3, materials=materials[:1])
    two = Scene(positions=[[0, 0, 0], [0, 0, 3e-3]], radii=1e-3, materials=materials, material=[0, 1])
    assert not getattr(Features.of(one), t.switch) and getattr(Features.of(two), t.switch)
    assert t.switch in Features.of(two).terms and t.switch not in Features.of(one).terms
    # the pair table: (Y*, G*, beta, mu), then the term's columns mixed from the two materials, in real4s
    table = two.pair_table((t.switch,))
    assert table.shape == (2, 2, 4 * law.pair_real4s((t.switch,)))
    assert np.array_equal(table[:, :, :4], two.pair_table())
    for k, c in enumerate(t.columns):
        for a in range(2):
            for b in range(2):
                assert table[a, b, 4 + k] == c.mix(materials[a], materials[b])
    assert not table[:, :, 4 + len(t.columns):].any()
    if t.friction:
        with pytest.raises(ParameterError, match="needs friction > 0"):
            Scene(positions=[[0, 0, 0]], radii=1e-3, materials=(materials[1].__class__(
                friction=0.0, **{q.name: q.hi for q in t.parameters}),))
        with pytest.raises(ParameterError, match="needs friction"):
            Features(friction=False, terms=(t.switch,))


@pytest.mark.parametrize("q", law.material_parameters(), ids=lambda q: q.name)
def test_every_declared_material_parameter_is_a_material_field_and_a_scene_key_with_its_range(q):
    assert Material.__dataclass_fields__[q.name].default == q.default and q.name in Material.__doc__
    key = SCHEMA["material"][q.name]
    assert (key.default, key.lo, key.hi, key.lo_open, key.doc, key.unit) == (q.default, q.lo, q.hi, q.lo_open, q.doc,
                                                                            q.unit)
    assert key.omit_at_default  # a term off leaves the scene text, and so every stored run id, as it was
    row = next(r for r in schema_rows() if r["key"] == f"material.{q.name}")
    schema_md = (Path(__file__).resolve().parent.parent / "docs" / "schema.md").read_text()
    assert f"| `material.{q.name}` | {row['unit']} | {row['range']} |" in schema_md
    assert getattr(Material(**{q.name: q.hi}), q.name) == q.hi
    for bad in (q.lo - 1e-3 * (q.hi - q.lo), q.hi * 1.001 + 1e-3, float("nan")):
        with pytest.raises(ParameterError, match=f"{q.name}.*must lie in"):
            Material(**{q.name: bad})
        with pytest.raises(ParameterError, match=f"material.{q.name}"):
            load_dict({"material": {q.name: bad}})
