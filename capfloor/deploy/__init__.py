"""A trained policy outside capfloor: ONNX (fp32 and int8) and lerobot exports, and its latency."""

from capfloor.deploy.bench import bench, bench_policy, floor_latency, format_result
from capfloor.deploy.lerobot import capfloor_checkpoint, export_lerobot, import_lerobot, is_lerobot_pretrained
from capfloor.deploy.onnx import (
    EXPORT_FORMATS,
    export,
    export_onnx,
    export_onnx_policy,
    register_export_format,
)
from capfloor.deploy.quantize import calibration_from_demos, export_onnx_int8

__all__ = [
    "EXPORT_FORMATS",
    "bench",
    "bench_policy",
    "calibration_from_demos",
    "capfloor_checkpoint",
    "export",
    "export_lerobot",
    "export_onnx",
    "export_onnx_int8",
    "export_onnx_policy",
    "floor_latency",
    "format_result",
    "import_lerobot",
    "is_lerobot_pretrained",
    "register_export_format",
]
