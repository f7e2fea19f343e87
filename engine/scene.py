"""Scenes: what a shaded frame simulates beyond its primary rays.

Every effect is off unless the scene asks for it, and an effect that is off is never
run: the renderer executes one pass per enabled effect (``engine.effects.PASSES``:
shadow rays, AO rays, fog...) and skips the others entirely, so there is no per-pixel
test of disabled effects.

Secondary rays (shadow, AO) start, by default, one voxel off the surface
(``secondary_origin="offset"``, see ``engine.effects``): the picture of the smooth surface
the voxels stand for, without the acne and banding the voxel staircase casts on itself.
``secondary_origin="face"`` starts them exactly on the hit voxel's entry face instead: the
exact answer for the voxel geometry, which the study measures.

Anti-aliasing (``samples`` > 1) casts that many primary rays a pixel on a fixed pattern
(``engine.camera.SAMPLE_PATTERNS``) and averages their colours; it applies to shaded
frames, the other modes cast one ray a pixel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import effects as _effects
from ._validate import bounded_point, finite_vector, scaled_direction
from .camera import SAMPLE_PATTERNS
from .errors import SceneError


def _vec(v, what):
    return finite_vector(v, what, SceneError)


def _rgb(v, what):
    a = _vec(v, what)
    if (a < 0).any() or (a > 255).any():
        raise SceneError(f"{what} must be three values in 0..255, got {a.tolist()}")
    return tuple(int(round(x)) for x in a)


MAX_AO_SAMPLES = 256  # AO rays a hit pixel may ask for


@dataclass(frozen=True)
class Light:
    """A directional light (``direction``: where its light travels) or a point light
    (``position``). With neither it is a headlight along the camera's view."""

    direction: tuple | None = None
    position: tuple | None = None
    intensity: float = 1.0
    shadows: bool = False

    def __post_init__(self):
        if self.direction is not None and self.position is not None:
            raise SceneError("a light has either a direction or a position, not both")
        if self.direction is not None:  # kept scaled to a largest component of +-1 (_validate.scaled_direction)
            d = scaled_direction(self.direction, "light direction", SceneError)
            object.__setattr__(self, "direction", tuple(float(x) for x in d))
        if self.position is not None:
            p = bounded_point(self.position, "light position", SceneError)
            object.__setattr__(self, "position", tuple(float(x) for x in p))
        if not (isinstance(self.intensity, (int, float)) and math.isfinite(self.intensity)
                and self.intensity >= 0):
            raise SceneError(f"light intensity must be a finite number >= 0, got {self.intensity!r}")
        object.__setattr__(self, "shadows", bool(self.shadows))

    @property
    def is_headlight(self) -> bool:
        return self.direction is None and self.position is None


@dataclass(frozen=True)
class Scene:
    """Lights and effects of a shaded frame; see the module docstring."""

    lights: tuple = field(default_factory=lambda: (Light(),))
    ambient: float = 0.15
    ao_samples: int = 0
    ao_radius: float = 8.0
    smooth_normals: bool = True
    fog: tuple | None = None
    background: tuple = (255, 255, 255)
    color: tuple = (200, 200, 210)
    seed: int = 0
    secondary_origin: str = "offset"
    ao_blur: int = 0
    samples: int = 1

    def __post_init__(self):
        lights = tuple(self.lights) if self.lights is not None else ()
        for l in lights:
            if not isinstance(l, Light):
                raise SceneError(f"lights must be engine.Light objects, got {type(l).__name__}")
        object.__setattr__(self, "lights", lights)
        if not (isinstance(self.ambient, (int, float)) and 0 <= self.ambient <= 1):
            raise SceneError(f"ambient must be in [0, 1], got {self.ambient!r}")
        if (not isinstance(self.ao_samples, (int, np.integer)) or isinstance(self.ao_samples, bool)
                or not 0 <= self.ao_samples <= MAX_AO_SAMPLES):
            raise SceneError(f"ao_samples must be an integer in [0, {MAX_AO_SAMPLES}], got {self.ao_samples!r}")
        if not (isinstance(self.ao_radius, (int, float)) and math.isfinite(self.ao_radius)
                and self.ao_radius > 0):
            raise SceneError(f"ao_radius must be a positive number of voxels, got {self.ao_radius!r}")
        if self.fog is not None:
            try:
                # a bare density fogs towards the background colour
                if isinstance(self.fog, bool):
                    raise TypeError
                density, fog_color = ((self.fog, self.background) if isinstance(self.fog, (int, float))
                                      else self.fog)
                density = float(density)
            except (TypeError, ValueError):
                raise SceneError("fog must be (density, (r, g, b))") from None
            if not (math.isfinite(density) and density >= 0):
                raise SceneError(f"fog density must be a finite number >= 0, got {density!r}")
            object.__setattr__(self, "fog", (density, _rgb(fog_color, "fog colour")))
        object.__setattr__(self, "background", _rgb(self.background, "background"))
        object.__setattr__(self, "color", _rgb(self.color, "color"))
        object.__setattr__(self, "smooth_normals", bool(self.smooth_normals))
        if self.secondary_origin not in _effects.SECONDARY_ORIGINS:
            raise SceneError(f"secondary_origin must be one of {', '.join(_effects.SECONDARY_ORIGINS)}, "
                             f"got {self.secondary_origin!r}")
        if (not isinstance(self.ao_blur, (int, np.integer)) or isinstance(self.ao_blur, bool)
                or not 0 <= self.ao_blur <= _effects.MAX_AO_BLUR):
            raise SceneError(f"ao_blur must be an integer in [0, {_effects.MAX_AO_BLUR}] pixels, "
                             f"got {self.ao_blur!r}")
        if (not isinstance(self.samples, (int, np.integer)) or isinstance(self.samples, bool)
                or int(self.samples) not in SAMPLE_PATTERNS):
            raise SceneError(f"samples must be one of {sorted(SAMPLE_PATTERNS)}, got {self.samples!r}")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) or self.seed < 0:
            raise SceneError(f"seed must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "ao_blur", int(self.ao_blur))
        object.__setattr__(self, "samples", int(self.samples))
        object.__setattr__(self, "seed", int(self.seed))

    def effects(self) -> list[str]:
        """The effects (passes) a shaded frame of this scene runs, in order."""
        return [p.name for p in _effects.enabled(self)]

    def rays_per_hit(self) -> dict[str, int]:
        """Upper bound of the secondary rays a shaded frame casts per hit primary ray, by kind
        (a frame casts ``samples`` primary rays a pixel)."""
        return _effects.rays_per_hit(self)

    @classmethod
    def with_every_effect(cls) -> "Scene":
        """A scene that runs every pass (warm-up compiles each pass's kernels with it)."""
        return cls(lights=(Light(direction=(0, -1, 0), shadows=True), Light(), Light(position=(0.5, 2.0, 0.5),
                                                                                     shadows=True)),
                   ao_samples=1, ao_blur=1, fog=(1.0, (255, 255, 255)), samples=4)


DEFAULT_SCENE = Scene()

#: a scene's request parameters (the service's names) -> the Scene field each sets: the
#: scene-wide ones, then each pass's own (engine.effects.PASSES)
SCENE_PARAMS: dict[str, str] = {"lights": "lights", "ambient": "ambient", "background": "background",
                                "color": "color", "samples": "samples"}
for _p in _effects.PASSES:
    SCENE_PARAMS.update(_p.params)
