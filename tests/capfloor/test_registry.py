"""One registry style: ``minerva_models.registry.Registry`` behind the executors, and its subclass
``capfloor.common.registry.Registry`` (raising CapfloorError) behind task sets, search backends and
export formats, each with a one-line unknown-name error."""

from __future__ import annotations

import subprocess
import sys
import types

import pytest

from capfloor.common.errors import CapfloorError
from capfloor.common.registry import Registry


def test_entries_keep_registration_order_and_a_second_registration_replaces():
    reg: Registry[int] = Registry("widget")
    reg.register("b", 1)
    reg.register("a", 2)
    reg.register("b", 3)
    assert reg.names() == ["b", "a"] and list(reg) == ["b", "a"]
    assert reg.get("b") == 3 and "a" in reg and "c" not in reg


def test_an_unknown_name_is_a_one_line_error_listing_the_names_and_the_hint():
    reg: Registry[int] = Registry("widget", hint="or a path to your own")
    reg.register("knob", 1)
    reg.register("dial", 2)
    with pytest.raises(CapfloorError) as info:
        reg.get("knbo")
    assert str(info.value) == "unknown widget 'knbo' (valid: knob, dial, or a path to your own)"
    with pytest.raises(CapfloorError, match=r"unknown widget 'x' \(valid: none registered\)"):
        Registry("widget").get("x")


def test_built_in_modules_register_on_the_first_lookup(tmp_path, monkeypatch):
    reg: Registry[int] = Registry("widget", modules=("_widgets_absent", "_widgets_builtin"))
    holder = types.ModuleType("_widgets_holder")
    holder.REG = reg
    monkeypatch.setitem(sys.modules, "_widgets_holder", holder)
    (tmp_path / "_widgets_builtin.py").write_text(
        "import _widgets_holder\n_widgets_holder.REG.register('gear', 7)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "_widgets_builtin", raising=False)
    reg.register("user", 1)  # registering does not load the built-ins
    assert "_widgets_builtin" not in sys.modules
    assert reg.get("gear") == 7 and reg.names() == ["user", "gear"]  # the absent module is skipped


def test_a_built_in_module_whose_dependency_is_missing_still_raises(tmp_path, monkeypatch):
    (tmp_path / "_widgets_broken.py").write_text("import _no_such_dependency_of_widgets\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError, match="_no_such_dependency_of_widgets"):
        Registry("widget", modules=("_widgets_broken",)).names()


def test_the_real_registries_load_their_built_ins_on_first_use():
    code = (
        "from capfloor.search.backend import backend_kinds\n"
        "from capfloor.tasksets.registry import taskset_names\n"
        "from capfloor.deploy.onnx import EXPORT_FORMATS\n"
        "print(backend_kinds(), taskset_names()[:2], EXPORT_FORMATS.names())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['train_eval', 'oracle'] ['tabletop', 'tabletop_spatial'] ['onnx', 'lerobot']"


def test_a_registered_task_set_backend_and_export_format_are_found_by_name(tmp_path, monkeypatch):
    from capfloor.deploy import onnx
    from capfloor.search import backend
    from capfloor.tasksets import registry
    from capfloor.tasksets.tabletop import make_tabletop

    for module, attr in ((registry, "TASKSETS"), (backend, "BACKENDS"), (onnx, "EXPORT_FORMATS")):
        monkeypatch.setattr(module, attr, Registry(getattr(module, attr).kind))
    registry.register_taskset("my_goal", lambda: make_tabletop(suites=["tabletop_goal"]))
    assert registry.taskset_names() == ["my_goal"] and registry.get_taskset("my_goal").name == "tabletop_goal"
    backend.register_backend("echo", lambda cfg, spec: (cfg, spec))
    assert backend.make_backend("cfg", {"kind": "echo", "x": 1}) == ("cfg", {"x": 1})
    onnx.register_export_format("copy", lambda ckpt, out: out / ckpt.name)
    (tmp_path / "ck").mkdir()
    assert onnx.export(tmp_path / "ck", "copy", tmp_path / "o") == tmp_path / "o" / "ck"


@pytest.mark.parametrize(
    ("lookup", "message"),
    [
        ("taskset", "unknown task set 'nope' (valid: tabletop, "),
        ("backend", "unknown backend 'nope' (valid: train_eval, oracle)"),
        ("export", "unknown export format 'nope' (valid: onnx, lerobot)"),
    ],
)
def test_each_registry_names_what_it_knows_when_a_name_is_unknown(lookup, message, tmp_path):
    from capfloor.deploy.onnx import export
    from capfloor.search.backend import make_backend
    from capfloor.tasksets.registry import get_taskset

    calls = {
        "taskset": lambda: get_taskset("nope"),
        "backend": lambda: make_backend(None, {"kind": "nope"}),
        "export": lambda: export(tmp_path, "nope", tmp_path / "o"),
    }
    with pytest.raises(CapfloorError) as info:
        calls[lookup]()
    assert str(info.value).startswith(message) and "\n" not in str(info.value)
    if lookup == "taskset":
        assert str(info.value).endswith(", or module:factory for your own)")
