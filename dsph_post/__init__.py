"""dsph-post: post-processing of DualSPHysics outputs.

Find where SPH smoothing crosses discontinuities, where the vorticity is coherent, and how
much a segmentwise smoothing would move those particles; written for ParaView.
"""

from .errors import DsphPostError, InputError, SettingsError
from .frame import CaseConstants, Frame, MkBlock, RawPart, build_frame

__version__ = "0.1.0"

__all__ = [
    "CaseConstants",
    "DsphPostError",
    "Frame",
    "InputError",
    "MkBlock",
    "RawPart",
    "SettingsError",
    "__version__",
    "build_frame",
]
