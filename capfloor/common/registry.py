"""capfloor's registries (task sets, search backends, export formats): minerva_models' one registry
class, raising :class:`CapfloorError` for an unknown name.

    FORMATS = Registry("export format")
    FORMATS.register("onnx", export_onnx)
    FORMATS.get("onnx")  # -> export_onnx; an unknown name raises a one-line CapfloorError listing the names
"""

from __future__ import annotations

from typing import TypeVar

from capfloor.common.errors import CapfloorError
from minerva_models.registry import Registry as _Registry

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(_Registry[T]):
    """A :class:`minerva_models.registry.Registry` whose unknown names raise :class:`CapfloorError`."""

    error = CapfloorError
