"""The package loads its modules on first use: importing it (or its registry) leaves torch unloaded,
so a program can set torch's threading first; every public name still resolves."""

from __future__ import annotations

import subprocess
import sys

import pytest

import minerva_models


def test_importing_the_package_and_its_registry_does_not_load_torch():
    code = "import sys, minerva_models, minerva_models.registry; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_every_public_name_resolves_to_its_module_s_object():
    assert minerva_models.__all__ == list(minerva_models._EXPORTS)
    from minerva_models import executors, policy

    assert minerva_models.MinervaPolicy is policy.MinervaPolicy
    assert minerva_models.EXECUTORS is executors.EXECUTORS
    assert all(getattr(minerva_models, name) is not None for name in minerva_models.__all__)
    assert set(minerva_models.__all__) <= set(dir(minerva_models))
    with pytest.raises(AttributeError, match="no attribute 'NoSuchThing'"):
        minerva_models.NoSuchThing  # noqa: B018 - the lookup is the test
