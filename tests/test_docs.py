"""Documentation that cannot go stale: every parameter and gain is documented."""

import dataclasses
from pathlib import Path

from dtaas.control.gains import SCHEMA
from dtaas.paramdoc import render
from dtaas.params import group_classes

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_parameters_page_is_the_rendering_of_the_code():
    shipped = (DOCS / "parameters.md").read_text(encoding="utf-8")
    assert shipped.strip() == render().strip(), \
        "regenerate: python -m dtaas.paramdoc > docs/parameters.md"


def test_every_parameter_has_unit_meaning_and_source():
    for table, cls in group_classes().items():
        for f in dataclasses.fields(cls):
            for key in ("unit", "doc", "source"):
                assert f.metadata[key], f"{table}.{f.name} lacks {key}"
            assert f"`{f.name}`" in render()


def test_every_gain_has_a_unit():
    for section, gains in SCHEMA.items():
        for key, g in gains.items():
            assert g.unit and g.doc, f"{section}.{key}"


def test_every_disturbance_channel_and_shape_is_in_the_scenario_docs():
    from dtaas.plant.layout import DISTURBANCE_CHANNELS
    from dtaas.scenario import _DIST_SHAPES
    text = (DOCS / "scenarios.md").read_text(encoding="utf-8")
    for name in DISTURBANCE_CHANNELS:
        assert f"`{name}`" in text, name
    for shape in _DIST_SHAPES:
        assert f'"{shape}"' in text, shape
