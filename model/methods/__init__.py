"""NeatNet and the paper's baselines behind one interface (see model.methods.base)."""

from model.methods.base import (
    REGISTRY,
    Method,
    NotApplicable,
    Pose,
    Target,
    TrainingData,
    UserExamples,
    available_methods,
    get_method,
    load_method,
    register,
    save_method,
    target_from_names,
)

__all__ = [
    "REGISTRY",
    "Method",
    "NotApplicable",
    "Pose",
    "Target",
    "TrainingData",
    "UserExamples",
    "available_methods",
    "get_method",
    "load_method",
    "register",
    "save_method",
    "target_from_names",
]
