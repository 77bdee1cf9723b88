"""Write docs/studies.md, the study YAML reference, from the config dataclasses' docstrings.

    .venv/bin/python scripts/gen_study_docs.py            # rewrite docs/studies.md
    .venv/bin/python scripts/gen_study_docs.py --check    # exit 1 if docs/studies.md is out of date

Each section of a study file is one dataclass, and every field is documented once, in its class's
``Attributes:`` docstring section. This script reads those sections, with each field's type and default
from ``dataclasses.fields``, and renders them as Markdown. A field with no line there stops the script
with an error that names it, so a new field cannot reach the reference undocumented.
``tests/capfloor/test_docs.py`` regenerates the page and fails when the committed file differs.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "studies.md"


@dataclass(frozen=True)
class Section:
    """One section of a YAML file: its key, the dataclass it loads into, and what to say around it.

    Attributes:
        key: where the section sits in the file (``space``, ``variants[]``; empty for the top level).
        cls: the dataclass the section loads into.
        note: Markdown printed after the class's summary line.
        skip: fields the file may not set here, with the reason printed instead of their entry.
        docs_from: further classes whose ``Attributes:`` document fields that ``cls`` leaves out.
        defaults: Markdown for defaults that the loader supplies in place of the dataclass's own.
        show_defaults: False where the dataclass defaults are not what a file gets (a model file
            starts from its ``base:`` preset).
    """

    key: str
    cls: type
    note: str = ""
    skip: tuple[tuple[str, str], ...] = ()
    docs_from: tuple[type, ...] = ()
    defaults: tuple[tuple[str, str], ...] = ()
    show_defaults: bool = True


def _sections() -> list[tuple[str, str, str, list[Section]]]:
    """The reference's parts: (title, anchor prefix, intro, sections), in page order."""
    from capfloor.configs.eval import EvalOptions
    from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
    from capfloor.configs.train import TrainConfig
    from capfloor.sweep.config import EvalSpec, SweepConfig, Throughput, VariantConfig
    from minerva_models import MinervaConfig

    train_note = (
        "The `train:` section of a study or a sweep (and a variant's `train:`) sets fields of the "
        "training run. Each trial fills in the rest."
    )
    study = [
        Section("", StudyConfig),
        Section("space", SpaceConfig),
        Section(
            "train",
            TrainConfig,
            train_note,
            skip=(
                ("tasks", "the file's top-level `tasks`"),
                ("model", "each candidate's model (a search) or each variant's (a sweep)"),
                ("seed", "the training seeds: a study's `seed + i`, a sweep's `seeds`"),
            ),
            defaults=(("dataset", "`null`"),),
        ),
        Section("eval", EvalBudget),
        Section("decision", DecisionConfig),
    ]
    sweep = [
        Section("", SweepConfig),
        Section("variants[]", VariantConfig),
        Section(
            "eval",
            EvalSpec,
            "The sweep's `eval:` and each variant's `eval:` (the variant's fields win).",
            docs_from=(EvalOptions,),
        ),
        Section("throughput", Throughput),
    ]
    model = [
        Section(
            "",
            MinervaConfig,
            "`base:` (required) names the preset the file starts from; every other key is a field "
            "below and overrides the preset. `n_tasks`, `views`, `state_dim` and `action_dim` always "
            "come from the task set. A search's `space.overrides` sets the same fields.",
            show_defaults=False,
        )
    ]
    return [
        (
            "Search studies",
            "study",
            "`capfloor search --study FILE` (and `capfloor search --tasks NAME`, which reads "
            "`studies/NAME.yaml`) loads these sections. `--set KEY=VALUE` overrides any field by its "
            "dotted path (`--set train.steps=300`, `--set decision.seeds=3`).",
            study,
        ),
        (
            "Sweep files",
            "sweep",
            "`capfloor sweep FILE` (`studies/paper/*.yaml`) loads a grid of variants x training seeds. "
            "Its `train:` section is the [training section](#study-train) above, and its `demos:` is a "
            "study's. `--set KEY=VALUE` works as for a search (`--set seeds=[0]`).",
            sweep,
        ),
        (
            "Model files",
            "model",
            "`--model FILE` (`capfloor train`, `capfloor distill`) and a sweep's `model:` take a YAML "
            "file of MinervaConfig fields on top of a preset.",
            model,
        ),
    ]


_ENTRY = re.compile(r"^(\w+(?:\s*/\s*\w+)*):(?:\s+(.*))?$")
_ROLE = re.compile(r":(?:func|class|meth|attr|mod|data|obj):`~?([^`]+)`")


def attribute_docs(cls: type) -> dict[str, str]:
    """``{field: text}`` from the ``Attributes:`` section of ``cls``'s docstring (Google style).

    An entry is ``name: text`` with continuation lines indented deeper; ``a / b / c: text`` documents
    several fields at once.
    """
    lines = (inspect.getdoc(cls) or "").splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes:")
    except StopIteration:
        return {}
    docs: dict[str, list[str]] = {}
    current: list[list[str]] = []
    indent = None
    for line in lines[start + 1 :]:
        if not line.strip():
            continue
        depth = len(line) - len(line.lstrip())
        if depth == 0:
            break  # the next docstring section
        indent = depth if indent is None else indent
        match = _ENTRY.match(line.strip()) if depth == indent else None
        if match:
            current = []
            for name in re.split(r"\s*/\s*", match.group(1)):
                text = docs.setdefault(name, [])
                current.append(text)
                if match.group(2):
                    text.append(match.group(2))
        else:
            for text in current:
                text.append(line.strip())
    return {name: " ".join(text) for name, text in docs.items()}


def _summary(cls: type) -> str:
    doc = inspect.getdoc(cls) or ""
    return " ".join(doc.split("\n\n")[0].split())


def _inline(text: str) -> str:
    """reST to Markdown: ``x`` and :role:`x` become `x`; outside code, ``<`` and ``*`` are escaped."""
    text = _ROLE.sub(r"``\1``", text).replace("``", "`")
    parts = text.split("`")
    for i in range(0, len(parts), 2):  # the even parts lie outside code spans
        parts[i] = parts[i].replace("<", "&lt;").replace("*", r"\*")
    return "`".join(parts)


def _yaml_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_yaml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, str):
        return value if value else '""'
    return repr(value)


def _default(field: dataclasses.Field) -> str:
    """``default `x```, ``required`` or, for a nested section, ``a section``."""
    if field.default is not dataclasses.MISSING:
        value = field.default
    elif field.default_factory is not dataclasses.MISSING:
        value = field.default_factory()
    else:
        return "required"
    if dataclasses.is_dataclass(value):
        return "a section"
    return f"default `{_yaml_value(value)}`"


def _type(field: dataclasses.Field) -> str:
    kind = field.type if isinstance(field.type, str) else getattr(field.type, "__name__", str(field.type))
    return f"`{kind}`"


def render_section(section: Section, prefix: str) -> str:
    """One section: its heading, its class's summary and note, and one entry per field."""
    cls = section.cls
    docs: dict[str, str] = {}
    for source in (*section.docs_from, cls):
        docs.update(attribute_docs(source))
    skipped, defaults = dict(section.skip), dict(section.defaults)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted((set(skipped) | set(defaults)) - set(names))
    if unknown:
        raise SystemExit(f"error: {cls.__name__} has no field {unknown[0]} (fix its Section in {__file__})")
    module = cls.__module__.replace(".", "/") + ".py"
    title = f"`{section.key}:`" if section.key else "Top level"
    anchor = prefix + ("-" + section.key.replace("[]", "") if section.key else "")
    out = [f"### {title} {{#{anchor}}}", ""]
    out += [f"{_inline(_summary(cls))} (`{cls.__name__}` in `{module}`)", ""]
    if section.note:
        out += [section.note, ""]
    for field in dataclasses.fields(cls):
        if field.name in skipped:
            out.append(f"- `{field.name}`: not in this section ({skipped[field.name]}).")
            continue
        if field.name not in docs:
            raise SystemExit(
                f"error: {cls.__name__}.{field.name} is not documented (add it to the Attributes: "
                f"section of {cls.__name__}'s docstring in {module})"
            )
        about = _type(field)
        if section.show_defaults:
            default = f"default {defaults[field.name]}" if field.name in defaults else _default(field)
            about += f", {default}"
        out.append(f"- **`{field.name}`** ({about}): {_inline(docs[field.name])}")
    return "\n".join(out) + "\n"


def _demos_keys() -> str:
    from capfloor.demos.record import record_demos

    fixed = {"taskset", "out", "overwrite", "progress", "on_episode"}
    params = [p for p in inspect.signature(record_demos).parameters.values() if p.name not in fixed]
    keys = ", ".join(f"`{p.name}` (default `{_yaml_value(p.default)}`)" for p in params)
    return (
        "### `demos:` {#study-demos}\n\n"
        "A mapping of `capfloor.demos.record_demos` arguments, in a study and in a sweep alike: when "
        "`train.dataset` holds no finished recording of the task set's current tasks, the scripted "
        f"expert records it there first with these. The keys: {keys}.\n"
    )


def _presets() -> str:
    from minerva_models.presets import PRESETS

    return "The presets a `base:` may name: " + ", ".join(f"`{name}`" for name in PRESETS) + ".\n"


def render() -> str:
    """The whole of docs/studies.md."""
    parts = [
        "# Study files\n",
        "<!-- Generated by scripts/gen_study_docs.py from the config dataclasses' docstrings; "
        "do not edit by hand. -->\n",
        "A study file is YAML that loads into typed dataclasses and nothing else. A misspelt key or a "
        "bad value is refused, before anything is trained, with one line that names the field and the "
        "value. Each entry below reads `name` (type, default): what it does.\n",
        "Contents: [search studies](#search-studies), [sweep files](#sweep-files), "
        "[model files](#model-files).\n",
    ]
    for title, prefix, intro, sections in _sections():
        parts.append(f"## {title}\n")
        parts.append(intro + "\n")
        for section in sections:
            parts.append(render_section(section, prefix))
            if prefix == "study" and section.key == "decision":
                parts.append(_demos_keys())
        if prefix == "model":
            parts.append(_presets())
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/studies.md is out of date")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not OUT.is_file() or OUT.read_text() != text:
            print(f"{OUT.relative_to(ROOT)} is out of date (run scripts/gen_study_docs.py)", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
