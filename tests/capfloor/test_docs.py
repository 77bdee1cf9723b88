"""The docs cannot drift: docs/studies.md is what scripts/gen_study_docs.py writes from the config
dataclasses today, every field of those dataclasses is documented, and mkdocs.yml lists every page."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def _generator():
    spec = importlib.util.spec_from_file_location("gen_study_docs", ROOT / "scripts" / "gen_study_docs.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


def test_the_study_reference_is_what_the_config_docstrings_generate():
    gen = _generator()
    committed = (ROOT / "docs" / "studies.md").read_text()
    assert gen.render() == committed, "docs/studies.md is out of date: run scripts/gen_study_docs.py"


def test_every_field_of_every_section_has_an_entry():
    gen = _generator()
    text = gen.render()
    for _, _, _, sections in gen._sections():
        for section in sections:
            for field in dataclasses.fields(section.cls):
                assert f"`{field.name}`" in gen.render_section(section, "x"), (section.cls, field.name)
    assert "`max_trainings`" in text and "`batch_inits`" in text and "`history_grad`" in text


def test_an_undocumented_field_stops_the_generator_with_its_name():
    gen = _generator()

    @dataclasses.dataclass
    class Partly:
        """Two fields, one documented.

        Attributes:
            documented: it is.
        """

        documented: int = 1
        forgotten: int = 2

    with pytest.raises(SystemExit, match="Partly.forgotten is not documented"):
        gen.render_section(gen.Section("x", Partly), "x")


def test_attribute_entries_span_lines_and_may_name_several_fields():
    gen = _generator()

    class Doc:
        """Summary.

        Attributes:
            one: first line
                continued here.
            two / three: shared.

        Example::

            not: an attribute
        """

    assert gen.attribute_docs(Doc) == {
        "one": "first line continued here.",
        "two": "shared.",
        "three": "shared.",
    }


def test_mkdocs_nav_lists_every_page():
    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    listed = {page for entry in cfg["nav"] for page in entry.values()}
    pages = {p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")}
    assert listed == pages
