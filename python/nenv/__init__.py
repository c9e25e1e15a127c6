"""nenv: importance sampling of HDR environment maps.

>>> import nenv
>>> m = nenv.EnvMap.load("assets/envmaps/noon_grass_1k.hdr")
>>> s = nenv.Sampler(m, "alias")
>>> dirs, pdf = s.sample(u)          # u: float32 [N, 2] in [0, 1)^2
>>> rgb = nenv.Radiance(m, "bilinear").eval(dirs)

Directions are world directions with +Y up (``u = phi / 2pi``, ``v = theta / pi``,
``d = (sin phi sin theta, cos theta, -cos phi sin theta)``, Mitsuba 3's convention); densities are
per unit solid angle. The numbers are those of the ``nenv`` command line, bit for bit.
"""

from ._commands import EvalReport, evaluate, train
from ._errors import (
    ArgumentError,
    FileError,
    FormatError,
    ModelError,
    NenvError,
    NenvWarning,
    SetupError,
    UnsupportedError,
)
from ._nenv import (
    EnvMap,
    Radiance,
    Sampler,
    __version__,
    get_threads,
    sample_points,
    set_threads,
)

__all__ = [
    "ArgumentError",
    "EnvMap",
    "EvalReport",
    "FileError",
    "FormatError",
    "ModelError",
    "NenvError",
    "NenvWarning",
    "Radiance",
    "Sampler",
    "SetupError",
    "UnsupportedError",
    "__version__",
    "evaluate",
    "get_threads",
    "sample_points",
    "set_threads",
    "train",
]
