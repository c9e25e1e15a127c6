"""nenv's two comparison scenes as Mitsuba 3 scene dictionaries, with either emitter.

- ``parity``: the parity scene of Mitsuba's peer set-up (Spot scaled x1.6 standing on y = 0,
  a 40 x 40 floor, the camera of ``envmap_peer.py``, ``path`` with ``max_depth`` 8, i.e. up
  to 7 surface interactions, ``rr_depth`` 5), lit by ``potsdamer_platz_1k.hdr``.
- ``default``: nenv's default scene (``assets/scenes/default.toml``: two Spots, one rough
  copper, one diffuse, on a 10 x 10 floor, ``noon_grass_1k.hdr`` at scale 0.5, 16 surface
  interactions = Mitsuba ``max_depth`` 17). nenv's conductor is GGX with Schlick's Fresnel
  from ``f0``; Mitsuba's ``roughconductor`` takes an index of refraction, so ``f0`` becomes
  ``eta = (1 + sqrt(f0)) / (1 - sqrt(f0))``, ``k = 0`` (the same reflectance at normal
  incidence, a slightly different curve towards grazing): the scene is nenv's in geometry,
  light and camera, and both emitters render the same Mitsuba scene.
- ``away``: nenv's diffuse corner (``assets/scenes/diffuse.toml``), walls and a shelf that
  face away from the bright part of the map, lit by ``potsdamer_platz_1k.hdr``.

``emitter(kind, filename, ...)`` gives ``{"type": "envmap", ...}`` (Mitsuba's, ``kind =
"envmap"``) or ``{"type": "nenv_envmap", ...}``.
"""

import math
import os

import mitsuba as mi

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
ASSETS = os.path.join(REPO, "assets")
SPOT = os.path.join(ASSETS, "meshes", "spot.obj")
PARITY_MAP = os.path.join(ASSETS, "envmaps", "potsdamer_platz_1k.hdr")
DEFAULT_MAP = os.path.join(ASSETS, "envmaps", "noon_grass_1k.hdr")


def emitter(kind, filename, scale=1.0, **params):
    """An emitter dictionary: ``kind`` is ``"envmap"`` (Mitsuba's) or ``"nenv_envmap"``;
    ``params`` go to the emitter (``sampler``, ``compensation``, ...)."""
    d = {"type": kind, "filename": str(filename), "scale": float(scale)}
    d.update(params)
    return d


def _mesh_ymin(path):
    ymin = math.inf
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                ymin = min(ymin, float(line.split()[2]))
    return ymin


def _diffuse(albedo):
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(albedo)}}


def _film(width, height):
    return {
        "type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"},
        "pixel_format": "rgb", "component_format": "float32",
    }


def _sensor(fov, origin, target, width, height, spp):
    """A pinhole camera (horizontal ``fov``, +Y up, as nenv's) with an independent sampler."""
    return {
        "type": "perspective", "fov": fov, "fov_axis": "x",
        "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=target,
                                                   up=[0.0, 1.0, 0.0]),
        "film": _film(width, height),
        "sampler": {"type": "independent", "sample_count": spp},
    }


def _spot(at, degrees, bsdf):
    """nenv's Spot standing at ``at``, turned by ``degrees`` about +Y."""
    T = mi.ScalarTransform4f
    return {"type": "obj", "filename": SPOT,
            "to_world": T().translate(at) @ T().rotate([0, 1, 0], degrees), "bsdf": bsdf}


def parity(em, spp=64, width=256, height=256, max_depth=8):
    """The parity scene with emitter dictionary ``em``."""
    T = mi.ScalarTransform4f
    s, f = 1.6, 20.0
    spot_to_world = T().scale(s) @ T().translate([0.0, -_mesh_ymin(SPOT), 0.0])
    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": max_depth, "rr_depth": 5},
        "sensor": _sensor(40.0, [0.0, 2.2, 6.5], [0.0, 0.8, 0.0], width, height, spp),
        "emitter": em,
        "spot": {"type": "obj", "filename": SPOT, "to_world": spot_to_world,
                 "bsdf": _diffuse([0.8, 0.8, 0.8])},
        "floor": {"type": "rectangle",
                  "to_world": T([[f, 0, 0, 0], [0, 0, f, 0], [0, -f, 0, 0], [0, 0, 0, 1]]),
                  "bsdf": _diffuse([0.5, 0.5, 0.5])},
    }


def _conductor(f0, alpha):
    eta = [(1 + math.sqrt(c)) / (1 - math.sqrt(c)) for c in f0]
    return {
        "type": "roughconductor", "distribution": "ggx", "alpha": alpha,
        "eta": {"type": "rgb", "value": eta}, "k": {"type": "rgb", "value": [0.0, 0.0, 0.0]},
    }


def default(em, spp=64, width=480, height=300, max_depth=17):
    """nenv's default scene with emitter dictionary ``em`` (give it ``scale=0.5`` as
    ``default.toml`` does: ``emitter(kind, DEFAULT_MAP, scale=0.5)``)."""
    T = mi.ScalarTransform4f
    h = 5.0  # the 10 x 10 quad
    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": max_depth, "rr_depth": 3},
        "sensor": _sensor(40.0, [0.0, 1.6, 6.4], [0.0, 0.65, 0.0], width, height, spp),
        "emitter": em,
        "copper": _spot([-0.75, 0.73, 0.0], 215.0, _conductor([0.95, 0.64, 0.54], 0.12)),
        "cow": _spot([0.8, 0.73, -0.3], 150.0, _diffuse([0.75, 0.75, 0.72])),
        "floor": {"type": "rectangle",
                  "to_world": T([[h, 0, 0, 0], [0, 0, h, 0], [0, -h, 0, 0], [0, 0, 0, 1]]),
                  "bsdf": _diffuse([0.45, 0.45, 0.45])},
    }


def away(em, spp=64, width=320, height=200, max_depth=9):
    """nenv's diffuse corner (``assets/scenes/diffuse.toml``: two diffuse Spots on a 10 x 10
    floor, a back wall facing +Z, a side wall facing +X, a shelf facing down; many surfaces
    face away from the bright part of the map; 8 surface interactions = Mitsuba ``max_depth``
    9), lit by ``potsdamer_platz_1k.hdr``."""
    T = mi.ScalarTransform4f
    h = 5.0

    def quad(cx, cy, cz, ex, ey, albedo):
        """A rectangle centred at (cx, cy, cz) spanned by half-edges ex, ey (its normal is
        ex x ey)."""
        nx = [ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2],
              ex[0] * ey[1] - ex[1] * ey[0]]
        length = math.sqrt(sum(c * c for c in nx))
        nz = [c / length for c in nx]
        m = [[ex[0], ey[0], nz[0], cx], [ex[1], ey[1], nz[1], cy], [ex[2], ey[2], nz[2], cz],
             [0, 0, 0, 1]]
        return {"type": "rectangle", "to_world": T(m), "bsdf": _diffuse(albedo)}

    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": max_depth, "rr_depth": 5},
        "sensor": _sensor(45.0, [0.6, 1.7, 6.4], [0.0, 0.9, 0.0], width, height, spp),
        "emitter": em,
        "cow1": _spot([-0.9, 0.73, 0.3], 215.0, _diffuse([0.75, 0.6, 0.5])),
        "cow2": _spot([1.0, 0.73, -0.4], 150.0, _diffuse([0.7, 0.72, 0.75])),
        "floor": quad(0, 0, 0, [h, 0, 0], [0, 0, -h], [0.5, 0.5, 0.5]),
        "back": quad(0, 1.5, -2.0, [3.0, 0, 0], [0, 1.5, 0], [0.6, 0.55, 0.5]),
        "side": quad(-2.6, 1.5, 0, [0, 0, -2.0], [0, 1.5, 0], [0.5, 0.6, 0.5]),
        "shelf": quad(1.1, 2.1, -0.6, [1.1, 0, 0], [0, 0, 0.7], [0.8, 0.8, 0.8]),
    }


SCENES = {
    "parity": (parity, PARITY_MAP, 1.0),
    "default": (default, DEFAULT_MAP, 0.5),
    "away": (away, PARITY_MAP, 1.0),
}


def build(name, kind, spp=64, **params):
    """Scene ``name`` (``parity`` | ``default`` | ``away``) with emitter ``kind`` (``envmap`` |
    ``nenv_envmap``) and its map and scale; ``params``: width, height, or emitter ones."""
    fn, path, scale = SCENES[name]
    size = {k: params.pop(k) for k in ("width", "height", "max_depth") if k in params}
    return fn(emitter(kind, path, scale=scale, **params), spp=spp, **size)
