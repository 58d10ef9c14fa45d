"""dsph-post: post-processing of DualSPHysics outputs.

Find where SPH smoothing crosses discontinuities, where the vorticity is coherent, and how
much a segmentwise smoothing would move those particles; written for ParaView.

The notebook API (docs/api.md)::

    import dsph_post as dp

    run = dp.open_run("sample_data/CaseSloshing_out")   # repr: the `dsph-post info` text
    part = run.frame(3)                                  # or dp.read(path, part=3)
    res = dp.analyse(part, stages=["coherent"], coherent={"c": 2 / 3})
    res.to_pandas()                                      # stage arrays indexed by Idp

Importing the package is cheap: numpy, the readers and the stages load on first use of a
name below (module ``__getattr__``), so ``import dsph_post`` and ``dsph-post --help`` stay
fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .errors import DsphPostError, InputError, SettingsError

__version__ = "0.1.0"

#: Public names and the module that defines each (imported on first access).
_LAZY = {
    "CaseConstants": "frame",
    "Frame": "frame",
    "MkBlock": "frame",
    "RawPart": "frame",
    "build_frame": "frame",
    "Settings": "settings",
    "load_settings": "settings",
    "Run": "api",
    "Part": "api",
    "Analysis": "api",
    "open_run": "api",
    "read": "api",
    "analyse": "api",
    "detect_breaks": "api",
    "run": "api",
    "open_output": "api",
    "OutputFolder": "outputs",
}

__all__ = [
    "Analysis",
    "CaseConstants",
    "DsphPostError",
    "Frame",
    "InputError",
    "MkBlock",
    "OutputFolder",
    "Part",
    "RawPart",
    "Run",
    "Settings",
    "SettingsError",
    "__version__",
    "analyse",
    "build_frame",
    "detect_breaks",
    "load_settings",
    "open_output",
    "open_run",
    "read",
    "run",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and editors only
    from .api import (
        Analysis,
        Part,
        Run,
        analyse,
        detect_breaks,
        open_output,
        open_run,
        read,
        run,
    )
    from .frame import CaseConstants, Frame, MkBlock, RawPart, build_frame
    from .outputs import OutputFolder
    from .settings import Settings, load_settings


def __getattr__(name: str) -> Any:
    """Import a public name's module on first access (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'dsph_post' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public names (for tab completion)."""
    return sorted(set(globals()) | set(__all__))
