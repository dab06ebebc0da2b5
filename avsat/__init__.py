"""avsat: automated-vehicle car-following with acceleration and speed limits.

A python-control toolbox for the nonlinear oscillatory response of an
automated vehicle (AV) whose acceleration and speed saturate, by describing
functions (DF), incremental-input DFs and nonlinear simulation, after Li &
Zhou, Transportation Research Part B 201 (2025) 103315.

Public API
----------
Saturation
    Saturation nonlinearity; a `control.DescribingFunctionNonlinearity` with
    exact DF, dN/dA and incremental-input DF for asymmetric limits.
CarFollowingModel
    The car-following loop, defined once: transfer function, linear and
    nonlinear python-control systems, numpy block evaluation.
NonlinearFrequencyResponse
    Amplitude-dependent frequency response with ``.plot()``.
"""

__version__ = "0.1.0"

from .model import Block, CarFollowingModel
from .nonlinear import BiasAwareDF, DualInputDF, Saturation
from .response import NonlinearFrequencyResponse

__all__ = [
    "BiasAwareDF",
    "Block",
    "CarFollowingModel",
    "DualInputDF",
    "NonlinearFrequencyResponse",
    "Saturation",
    "__version__",
]
