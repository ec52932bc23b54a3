"""The 3D view: a viser scene of the skeleton (body and hands), fed with live or replayed poses.

:class:`SkeletonViewer` is the entry point; :mod:`backend.viewer.relay` serves it through the
FastAPI app (one port, one token).
"""

from backend.viewer.params import VIEWS, CameraView, ViewerParams, ViewerStats
from backend.viewer.scene import SkeletonViewer

__all__ = ["SkeletonViewer", "ViewerParams", "ViewerStats", "CameraView", "VIEWS"]
