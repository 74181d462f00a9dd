"""boxgrasp: grasp planning by minimum-volume box decomposition.

The method of Huebner, Ruthotto & Kragic (ICRA 2008) and Huebner & Kragic (IROS 2008), as pure
computation on numpy arrays: points in, boxes and (later) a plan out.
"""

from boxgrasp.box import MIN_EXTENT, Box, Face
from boxgrasp.errors import InputError
from boxgrasp.mvbb import mvbb, pca_box
from boxgrasp.plan import plan
from boxgrasp.points import preprocess
from boxgrasp.schema import Plan, PlanRequest
from boxgrasp.version import __version__

__all__ = [
    "MIN_EXTENT", "Box", "Face", "InputError", "Plan", "PlanRequest", "__version__", "mvbb",
    "pca_box", "plan", "preprocess",
]
