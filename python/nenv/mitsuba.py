"""nenv inside Mitsuba 3: the ``nenv_envmap`` emitter.

.. code-block:: python

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")          # or scalar_rgb, cuda_ad_rgb
    import nenv.mitsuba
    nenv.mitsuba.register()
    scene = nenv.mitsuba.load_file("scene.xml")   # mi.load_file + attach(scene)
    img = mi.render(scene, spp=64)

In a scene, ``nenv_envmap`` takes the place of ``envmap``::

    <emitter type="nenv_envmap">
        <string name="filename" value="sky.exr"/>
        <string name="sampler" value="alias"/>       <!-- alias (default) | pc | product -->
        <boolean name="compensation" value="true"/>  <!-- default; or a luminance level -->
        <float name="scale" value="1"/>
        <transform name="to_world"> ... </transform>
    </emitter>

Parameters:

- ``filename``: the map (.hdr / .exr), read by nenv's loader (its validation and messages);
  resolved like Mitsuba's own file parameters (relative to the scene file).
- ``sampler``: ``alias`` (the default: alias tables over rows then columns, O(1), the
  cheaper of the two and the one with the lower equal-time error in docs/mitsuba.md) or ``pc``
  (marginal then conditional CDF, two binary searches; its warp keeps the stratification of
  stratified sample points, so prefer it with Mitsuba's ``stratified`` / ``multijitter`` /
  ``ldsampler``); both sample each pixel with probability proportional to
  ``luminance * sin(theta)`` and uniformly inside it, so their density is the same.
  ``product``: the map times the cosine at the reference point (its geometric normal
  ``it.n``), exactly: 16 x 8 patches of the map, each bounded by the largest cosine over its
  bounding cone (at least ``product_floor``, default 1e-3, so the density stays positive
  wherever the map is: transmissive and back-lit surfaces stay unbiased), then ``pc``'s table
  inside the chosen patch; ``pdf_direction`` returns the same density for the same point.
  Points without a normal (media) sample the map alone. See docs/mitsuba.md.
- ``compensation``: MIS compensation (Karlik et al. 2019), on by default as in pbrt-v4:
  directions are sampled from ``max(Y - c, 0)`` with ``c`` the map's mean luminance over the
  sphere (``true`` / ``"mean"``), a given level (a number), or not at all (``false``). It
  relies on the integrator combining emitter samples with BSDF samples by MIS (``path``,
  ``volpath``, ``direct`` with both sample counts > 0); for emitter sampling alone (``direct``
  with ``bsdf_samples = 0``) set it to ``false``. ``sample_ray`` (light tracing) always uses
  the full distribution.
- ``filter``: ``bilinear`` (default: nenv's lookup between pixel centres, wrapping in ``u``,
  clamping in ``v``) or ``nearest``.
- ``scale``, ``to_world``: as in ``envmap``.

**The scene's bounding sphere.** Mitsuba gives C++ emitters the scene through ``set_scene``
when it builds the scene; it does not call Python emitters there. :func:`attach` does it (the
loaders here call it): it gives each ``nenv_envmap`` of the scene the scene's bounding sphere,
by the rule of Mitsuba's ``envmap`` (the sphere of ``scene.bbox()``, radius times
``1 + RayEpsilon``). Until then the emitter assumes a sphere of radius 1e12 around the origin:
shadow rays towards the map then still reach past all geometry, so ``path`` and ``volpath``
render correctly without :func:`attach`; only ``sample_ray`` (light tracing) needs the real
sphere and warns without it.
"""

import mitsuba as mi

from ._mitsuba_emitter import (
    FALLBACK_RADIUS,
    FILTERS,
    PRODUCT_FLOOR,
    SAMPLERS,
    PluginError,
    make_class,
)

__all__ = [
    "FALLBACK_RADIUS",
    "FILTERS",
    "NAME",
    "PRODUCT_FLOOR",
    "SAMPLERS",
    "PluginError",
    "attach",
    "emitter_class",
    "load_dict",
    "load_file",
    "load_string",
    "register",
]

#: The plugin's name in scene files.
NAME = "nenv_envmap"

_classes = {}


def emitter_class():
    """The ``nenv_envmap`` class of the active variant."""
    variant = mi.variant()
    if variant not in _classes:
        _classes[variant] = make_class()
    return _classes[variant]


def register():
    """Registers ``nenv_envmap`` with Mitsuba for the active variant (call again after
    ``mi.set_variant`` switches to another one). Returns the class."""
    cls = emitter_class()
    mi.register_emitter(NAME, lambda props: cls(props))
    return cls


def attach(scene):
    """Gives every ``nenv_envmap`` of ``scene`` the scene's bounding sphere (see the module
    documentation); call it again after moving geometry. Returns ``scene``."""
    cls = _classes.get(mi.variant())
    if cls is None:
        return scene
    for emitter in scene.emitters():
        if isinstance(emitter, cls):
            emitter.set_scene(scene)
    return scene


def load_file(path, **kwargs):
    """``mi.load_file`` followed by :func:`attach`."""
    return attach(mi.load_file(str(path), **kwargs))


def load_dict(scene_dict, **kwargs):
    """``mi.load_dict`` followed by :func:`attach`."""
    return attach(mi.load_dict(scene_dict, **kwargs))


def load_string(text, **kwargs):
    """``mi.load_string`` followed by :func:`attach`."""
    return attach(mi.load_string(text, **kwargs))

