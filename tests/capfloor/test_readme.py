"""Every line of README.md's "## Commands" block runs as written, in order, from an empty directory.

The lines are read from the README, so the test breaks when the README changes. Only budgets shrink:
the tabletop lines run on a one-task cut of the task set (``_tasksets:tiny_tabletop``, whose default
demos are still ``data/tabletop``), with a few training steps and rollouts, and the quick study's line
runs ``studies/tabletop.yaml`` with the same cuts. What a new user sees on the LIBERO line without its
data is what is asserted there: one error line, before anything is written.
"""

from __future__ import annotations

import json
import re
import shlex
import sys
from pathlib import Path

import yaml

from capfloor.cli import main
from capfloor.configs.study import STUDIES_DIR

README = Path(__file__).resolve().parents[2] / "README.md"
TINY = "_tasksets:tiny_tabletop"
# Per command, the options that cut its budget (replacing the README's value where it gives one).
BUDGETS = {
    "demos": {"--episodes-per-task": "1"},
    "train": {"--steps": "2", "--batch-size": "2", "--device": "cpu", "--quiet": None},
    "eval": {"--episodes": "1", "--workers": "1", "--quiet": None},
    "distill": {"--steps": "2", "--batch-size": "2", "--device": "cpu", "--quiet": None},
    "bench": {"--steps": "2", "--threads": "1"},
}


def readme_commands() -> list[list[str]]:
    """The argv of each line of the Commands block, comments dropped."""
    text = README.read_text()
    block = re.search(r"^## Commands\n+```bash\n(.*?)^```", text, re.S | re.M)
    assert block, "README.md has no '## Commands' bash block"
    lines = [shlex.split(line, comments=True) for line in block.group(1).splitlines()]
    return [argv for argv in lines if argv]


def _with_options(argv: list[str], options: dict[str, str | None]) -> list[str]:
    out = list(argv)
    for name, value in options.items():
        if name in out:
            if value is not None:
                out[out.index(name) + 1] = value
        else:
            out += [name] if value is None else [name, value]
    return out


def _tiny_quick_study(path: Path) -> Path:
    """``studies/tabletop.yaml`` on the one-task cut, two trainings of two steps, one rollout each."""
    study = yaml.safe_load((STUDIES_DIR / "tabletop.yaml").read_text())
    study["tasks"] = TINY
    study["train"].update(steps=2, batch_size=2, checkpoint_every=2)
    study["demos"].update(episodes_per_task=1)
    study["eval"].update(batch_inits=1, max_inits=1, workers=1)
    study["decision"].update(seeds=1, max_trainings=3)  # 2 for the bracket, 1 for the check
    path.write_text(yaml.safe_dump(study))
    return path


def _tiny(argv: list[str], study: Path) -> list[str]:
    verb, rest = argv[0], argv[1:]
    if verb == "demos" and rest and rest[0] == "tabletop":
        rest[0] = TINY
    if "--tasks" in rest and rest[rest.index("--tasks") + 1] == "tabletop":
        rest[rest.index("--tasks") + 1] = TINY
    if verb == "search" and "--tasks" not in rest and "--study" not in rest:
        rest += ["--study", str(study)]  # the quick study, as `make demo` runs it
    return [verb, *_with_options(rest, BUDGETS.get(verb, {}))]


def _run(argv: list[str], capsys, monkeypatch) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["capfloor", *argv])
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def test_every_readme_command_runs_as_written_from_an_empty_directory(tmp_path, capsys, monkeypatch):
    import huggingface_hub.constants
    import lerobot.utils.constants

    from capfloor.tasksets import get_taskset

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("CAPFLOOR_CACHE", str(tmp_path / "frames"))
    monkeypatch.setenv("COLUMNS", "400")  # rich wraps table cells at 80 columns off a terminal
    # A new user's empty Hugging Face cache, whatever this machine's holds.
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path / "hf" / "hub"))
    monkeypatch.setattr(lerobot.utils.constants, "HF_LEROBOT_HOME", tmp_path / "hf" / "lerobot")
    study = _tiny_quick_study(tmp_path / "quick.yaml")
    commands = readme_commands()
    verbs = [argv[1] for argv in commands]
    assert all(argv[0] == "capfloor" for argv in commands)
    assert {"tasks", "demos", "train", "eval", "distill", "search", "report", "bench"} <= set(verbs)

    for argv in commands:
        tiny = _tiny(argv[1:], study)
        code, out, err = _run(tiny, capsys, monkeypatch)
        line = shlex.join(argv)
        if tiny[:3] == ["search", "--tasks", "libero"]:
            # Without the simulator or the dataset: one line, and nothing written.
            assert code == 2, f"{line}: {out}{err}"
            assert len(err.strip().splitlines()) == 1 and err.startswith("error: "), err
            libero_ok, _ = get_taskset("libero").available()
            expected = "huggingface-cli download lerobot/libero" if libero_ok else "simulator"
            assert expected in err, err
            assert not (work / "runs" / "libero").exists()
            continue
        assert code == 0, f"{line} exited {code}: {err[-2000:]}"
        if tiny[0] == "tasks":
            row = next(r for r in out.splitlines() if r.startswith("│ tabletop "))
            assert "data/tabletop (absent: recorded on first use)" in row, row
    # What the lines left behind: the README's own paths.
    assert (work / "runs" / "m05" / "checkpoint" / "config.json").is_file()
    assert json.loads((work / "runs" / "tabletop" / "report" / "floor.json").read_text())
    teacher = json.loads((work / "runs/tabletop/trials/0001/train/checkpoint/config.json").read_text())
    student = json.loads((work / "runs" / "distilled" / "checkpoint" / "config.json").read_text())
    assert teacher["config"]["head"] == student["config"]["head"] == "l1"
