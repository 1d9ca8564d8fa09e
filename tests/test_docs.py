"""Documentation that cannot go stale: every parameter and gain is documented."""

import dataclasses
import re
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


ROOT = DOCS.parent
# a Markdown file named in prose: not part of a longer word or path
_CITED_MD = re.compile(r"(?<![\w/.\"'-])([\w][\w./-]*\.md)\b")
_OUTPUT_FILES = ("report.md",)          # written by `dtaas report`, not shipped


def _project_texts():
    yield ROOT / "README.md"
    yield from sorted(DOCS.glob("*.md"))
    for pattern in ("*.py", "*.toml"):
        yield from sorted((ROOT / "src" / "dtaas").rglob(pattern))
    yield from sorted((ROOT / "tests").glob("*.py"))
    yield from sorted((ROOT / "benchmarks").glob("*.py"))


def test_every_cited_markdown_file_is_in_the_repository():
    """Docs, docstrings, comments and help texts cite pages by their path in the repository
    (``docs/model.md``), and every page they cite exists."""
    dangling = []
    for path in _project_texts():
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for match in _CITED_MD.finditer(line):
                name = match.group(1)
                if name.endswith(_OUTPUT_FILES) or (ROOT / name).is_file():
                    continue
                dangling.append(f"{path.relative_to(ROOT)}:{number}: {name}")
    assert not dangling, "cited files not in the repository:\n" + "\n".join(dangling)


def test_docs_name_no_path_of_a_machine():
    for path in [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]:
        text = path.read_text(encoding="utf-8")
        assert "/work/" not in text and "/home/" not in text, path.name


def test_model_ranges_table_is_the_code():
    """docs/model.md sec. 13 quotes the Monte Carlo draws of dtaas.batch as they are."""
    from dtaas.paramdoc import RANGES_MARK, ranges_table
    text = (DOCS / "model.md").read_text(encoding="utf-8")
    assert text.count(RANGES_MARK) == 1
    shipped = text.split(RANGES_MARK, 1)[1].strip().split("\n\n", 1)[0]
    assert shipped == ranges_table(), \
        "regenerate the table after the marker: python -m dtaas.paramdoc --ranges"
