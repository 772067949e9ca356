"""Each term of the contact law is one kernel function and one reference function of the same name and
parameters (pyclog.core.law, clkernels/hertz_mindlin.h), registered once; the kernels' build switches
are the reference's keyword arguments. The numbers the two give are compared elsewhere (test_contact_law,
test_contact_stability, test_features); here the structure that keeps them twins."""

from __future__ import annotations

import inspect
import re

import pytest

from pyclog.core import device, law, model_id
from pyclog.core.features import Features
from pyclog.core.scene import Scene
from pyclog.errors import ParameterError

TWINS = ("hertz_normal", "viscous_damping", "mindlin_stiffness", "tangential_history", "spring_of_history",
         "history_of_spring", "mindlin_tangential", "saturated_shear", "hertz_mindlin")


def kernel_parameters(name: str) -> list[str]:
    src = (device.kernel_dir() / "hertz_mindlin.h").read_text()
    m = re.search(rf"inline \w+ {name}\(([^)]*)\)", src)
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
        if t.switch:
            assert t.switch in feature_fields and t.needed is not None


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
