"""perception: RGB-D -> grasps. Pipeline: segment -> geometry -> deproject -> detect."""

_LAZY = {
    "Camera": ("perception.camera", "Camera"),
    "detect_grasps": ("perception.detect", "detect_grasps"),
    "detect": ("perception.detect", "detect"),
    "DetectConfig": ("perception.detect", "DetectConfig"),
    "DetectionResult": ("perception.detect", "DetectionResult"),
    "predict_saliency": ("perception.segment", "predict_saliency"),
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'perception' has no attribute {name!r}")
