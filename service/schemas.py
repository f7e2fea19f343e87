"""Pydantic models of the requests (the answers' are :mod:`service.responses`).

What the engine owns is read from it: the structures (``engine.KINDS``), the modes
(``engine.MODES``), the surfaces (``engine.SURFACES``), the scene's defaults (``engine.Scene``) and the scene's request
parameters (``engine.SCENE_PARAMS``, one field each in :class:`SceneFields` or
:class:`SceneParams`). The service's own limits are constants here, except the
resolution cap, a setting (``VOXCAST_MAX_RESOLUTION``) that :class:`FrameSchemas` applies
to the models of one app.

The GET routes read the same models from the query string
(:func:`service.params.query_dependency`): one query parameter per field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from annotated_types import Ge, Le
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model, field_validator, model_validator

import engine

from .fieldtypes import RGB, TRANSPARENT, Background, Direction, Int, Up, Vec3, _integral

Structure = Literal[tuple(engine.KINDS)]
Mode = Literal[engine.MODES]
Format = Literal["png", "npy", "jpeg", "webp"]
View = Literal[tuple(engine.camera.VIEWS)]
Projection = Literal[engine.camera.PROJECTIONS]
Surface = Literal[engine.SURFACES]

MIN_RESOLUTION = 16
DEFAULT_RESOLUTION = 256
MAX_SIDE = 4096
MAX_PIXELS = 4 * 1024 * 1024  # "4 Mpixel": 2048x2048 is the largest square frame
MAX_AO_SAMPLES = engine.MAX_AO_SAMPLES
SecondaryOrigin = Literal[engine.SECONDARY_ORIGINS]
Samples = Literal[tuple(sorted(engine.SAMPLE_PATTERNS))]
#: A frame's lights: a body's ``lights``; a query's ``light`` and ``point_light`` take half as many
#: each, so that together they are never more (a limit on each list is one the document can state).
MAX_LIGHTS = 32
MAX_QUERY_LIGHTS = MAX_LIGHTS // 2
#: ``deadline_ms``'s bounds: a millisecond up to a minute (a longer one is no deadline)
MIN_DEADLINE_MS = 1
MAX_DEADLINE_MS = 60_000


_SCENE_DEFAULTS = {f.name: f.default for f in dataclasses.fields(engine.Scene)}


def scene_default(param: str) -> Any:
    """The engine's default for the Scene field that request parameter ``param`` sets."""
    return _SCENE_DEFAULTS[engine.SCENE_PARAMS[param]]


def is_power_of_two(n: int) -> bool:
    return n > 0 and not n & (n - 1)


def resolution_field(max_resolution: int) -> Any:
    # the enum is the document's way to say "a power of two" (the validator below checks it)
    powers = [1 << e for e in range(MIN_RESOLUTION.bit_length() - 1, max_resolution.bit_length())
              if MIN_RESOLUTION <= 1 << e <= max_resolution]
    return Field(
        default=min(DEFAULT_RESOLUTION, max_resolution), ge=MIN_RESOLUTION, le=max_resolution,
        json_schema_extra={"enum": powers},
        description=f"voxel grid resolution: a power of two from {MIN_RESOLUTION} to {max_resolution}",
    )


class FrameParams(BaseModel):
    """Everything that picks a frame but its scene: structure, grid resolution, camera and mode.

    Vectors are ``"x,y,z"`` in a query string, lists of three numbers in a JSON body.
    The resolution's upper limit here is the engine's; an app narrows it to its
    ``VOXCAST_MAX_RESOLUTION`` (:class:`FrameSchemas`). Strict, as every request model here:
    a JSON ``"64"`` or ``true`` is not a number, as the document says (a query's text is
    converted by FastAPI, per parameter, before the model sees it).
    """

    model_config = ConfigDict(extra="forbid", strict=True)

    structure: Structure = Field(default="k3tree", description="structure to cast through")
    resolution: Int = resolution_field(engine.MAX_RESOLUTION)
    width: Int = Field(default=640, ge=1, le=MAX_SIDE,
                       description="frame width in pixels (width*height at most 4 Mpixel)")
    height: Int = Field(default=480, ge=1, le=MAX_SIDE,
                        description="frame height in pixels (width*height at most 4 Mpixel)")
    eye: Vec3 | None = Field(
        default=None, examples=[(0.3, 0.2, 0.3)],
        description="camera position in the mesh's own coordinates; default: a diagonal view framing the mesh",
    )
    target: Vec3 | None = Field(
        default=None, description="point the camera looks at; default: the centre of the mesh's bounds"
    )
    up: Up | None = Field(
        default=None, description="camera up vector, not zero nor parallel to the view direction; default 0,1,0"
    )
    fov: float = Field(default=60.0, gt=1.0, lt=179.0, description="vertical field of view in degrees, 1 < fov < 179")
    mode: Mode = Field(
        default="shaded",
        description="`shaded` (the scene's lights and effects: Lambert headlight by default), `depth` (grey by "
                    "distance), `normals` (normal as colour), `jumps` (heatmap of traversal steps per ray); "
                    "only `shaded` casts secondary rays",
    )
    view: View | None = Field(
        default=None,
        description="a named view, auto-framed (the whole mesh in the frame, a small margin, any aspect ratio): "
                    "`iso` from (1,1,1), `front` along -z, `back`, `left`, `right`, `top` (down -y) or `bottom`, "
                    "for a world whose up is +y; `eye`, `target` and `up` given as well override the view's own; "
                    "left out: the default diagonal framing",
    )
    projection: Projection = Field(
        default="perspective",
        description="`perspective` (a pinhole camera, `fov`) or `orthographic` (parallel rays along the view "
                    "direction, `ortho_height` world units high; left out, auto-framed like the view)",
    )
    ortho_height: float | None = Field(
        default=None, gt=0.0, le=engine.camera.MAX_COORDINATE, allow_inf_nan=False,
        description="height in world units of an orthographic frame (`projection=orthographic` only); left out: "
                    "the height that frames the mesh",
    )

    @field_validator("resolution")
    @classmethod
    def _power_of_two(cls, v: int) -> int:
        if not is_power_of_two(v):
            raise ValueError(f"must be a power of two, got {v}")
        return v

    @model_validator(mode="after")
    def _pixels(self) -> "FrameParams":
        if self.width * self.height > MAX_PIXELS:
            raise ValueError(
                f"width, height: {self.width}x{self.height} is {self.width * self.height} pixels, "
                f"at most {MAX_PIXELS} (4 Mpixel)"
            )
        return self

    @model_validator(mode="after")
    def _ortho_height(self) -> "FrameParams":
        if self.ortho_height is not None and self.projection != "orthographic":
            raise ValueError("ortho_height: applies to orthographic frames only (projection=orthographic)")
        return self


class LightSpec(BaseModel):
    """One light of a scene: directional (``direction``) or a point light (``position``).

    The fields are ``engine.Light``'s, by name.
    """

    model_config = ConfigDict(
        extra="forbid", strict=True,
        # what _one_kind checks, in the document's words: not both a direction and a position
        json_schema_extra={"not": {"required": ["direction", "position"],
                                   "properties": {"direction": {"type": "array"}, "position": {"type": "array"}}}},
    )

    direction: Direction | None = Field(
        default=None,
        description="directional light: the direction its light travels, [x, y, z] in the mesh's coordinates "
                    "(e.g. [0, -1, 0] shines straight down -y); any non-zero length",
    )
    position: Vec3 | None = Field(
        default=None, description="point light: its position [x, y, z] in the mesh's own coordinates"
    )
    intensity: float = Field(default=1.0, ge=0.0, le=1e6, allow_inf_nan=False,
                             description="scale of the light's Lambert term, >= 0")
    shadows: bool = Field(default=False, description="cast a shadow ray per lit hit pixel towards this light")

    @model_validator(mode="after")
    def _one_kind(self) -> "LightSpec":
        if self.direction is not None and self.position is not None:
            raise ValueError("direction, position: a light has one or the other, not both")
        return self


class SceneFields(BaseModel):
    """The scene's parameters that a query string and a JSON body write alike (all but the lights).

    Every field is a key of ``engine.SCENE_PARAMS``, defaulting to the engine's default.
    A new effect's parameter is one more field here.
    """

    model_config = ConfigDict(extra="forbid", strict=True)

    ambient: float = Field(default=scene_default("ambient"), ge=0.0, le=1.0, allow_inf_nan=False,
                           description="constant light term, 0..1")
    ao: Int = Field(default=scene_default("ao"), ge=0, le=MAX_AO_SAMPLES,
                    description=f"ambient-occlusion rays per hit pixel, 0..{MAX_AO_SAMPLES}; 0 = off "
                                "(AO also needs ambient > 0)")
    ao_radius: float = Field(default=scene_default("ao_radius"), gt=0.0, le=1e6, allow_inf_nan=False,
                             description="how far an AO ray looks for an occluder, in voxels (> 0)")
    smooth: bool = Field(default=scene_default("smooth"),
                         description="true: stored per-voxel normals; false: the face the ray entered through "
                                     "(blocky look)")
    fog: float | None = Field(default=scene_default("fog"), ge=0.0, le=1e6, allow_inf_nan=False,
                              description="fog density (>= 0): a hit at distance d keeps exp(-fog * d / grid size) "
                                          "of its colour and fades to the background colour; left out (or null) "
                                          "= no fog")
    background: Background = Field(default=scene_default("background"), examples=[(255, 255, 255)],
                                   description="colour (integers 0..255) of pixels that hit nothing, and of the "
                                               "fog; `transparent`: an image with an alpha channel, the pixel's "
                                               "coverage (with `samples` > 1 the share of its samples that hit), "
                                               "png or webp only (the fog then fades to the default colour)")
    color: RGB = Field(default=scene_default("color"), examples=[(200, 200, 210)],
                       description="albedo (integers 0..255) of the model")
    secondary_origin: SecondaryOrigin = Field(
        default=scene_default("secondary_origin"),
        description="where shadow and AO rays start: `offset` (the default: 1 voxel off the surface, between the "
                    "smooth and the face normal, unless an exact probe finds a voxel there; no shadow acne, no "
                    "light through closed walls) or `face` (exactly on the hit voxel's entry face: the exact "
                    "answer for the voxel geometry, with its acne on curved surfaces)")
    ao_blur: Int = Field(default=scene_default("ao_blur"), ge=0, le=engine.MAX_AO_BLUR,
                         description=f"radius in pixels (0..{engine.MAX_AO_BLUR}) of a depth- and normal-aware blur "
                                     "of the ambient occlusion; 0 = none")
    samples: Samples = Field(default=scene_default("samples"),
                             description="primary rays per pixel on a fixed multisample pattern (anti-aliasing, "
                                         "`shaded` mode only); every one is cast and counted")


class SceneParams(SceneFields):
    """Lights and effects of a `shaded` frame. Every effect is off unless asked for."""

    lights: list[LightSpec] | None = Field(
        default=None, max_length=MAX_LIGHTS,
        description=f"at most {MAX_LIGHTS} lights; null or left out: the engine's default headlight (a light "
                    "along the view direction); []: no lights, ambient only. A light with neither `direction` "
                    "nor `position` is a headlight",
    )


class SceneQuery(SceneFields):
    """The scene as a query string writes it: the lights as repeatable ``light`` (directions) and
    ``point_light`` (positions) parameters sharing one ``shadows`` switch."""

    light: list[Direction] | None = Field(
        default=None, max_length=MAX_QUERY_LIGHTS, examples=[[(-1, -2, -1)]],
        description=f"a directional light: the direction its light travels (not zero), in the mesh's own "
                    f"coordinates; repeat for several lights (at most {MAX_QUERY_LIGHTS}). With neither `light` "
                    "nor `point_light`: the engine's default headlight (along the view direction)",
    )
    point_light: list[Vec3] | None = Field(
        default=None, max_length=MAX_QUERY_LIGHTS, examples=[[(0.3, 0.5, 0.3)]],
        description=f"a point light's position in the mesh's own coordinates; repeatable (at most "
                    f"{MAX_QUERY_LIGHTS})",
    )
    shadows: bool = Field(default=False,
                          description="`true`: every light given casts shadows (one shadow ray per lit hit pixel "
                                      "and light); with no light given, the default headlight does")

    def lights(self) -> list[LightSpec] | None:
        """The lights as a JSON body gives them (None: the engine's default headlight)."""
        lights = ([LightSpec(direction=d, shadows=self.shadows) for d in self.light or ()]
                  + [LightSpec(position=p, shadows=self.shadows) for p in self.point_light or ()])
        if not lights and self.shadows:
            lights = [LightSpec(shadows=True)]  # the default headlight, with shadows
        return lights or None


class FrameFormat(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    format: Format = Field(
        default="png",
        description="`png`: the frame as an image; `npy`: the raw depth per pixel as a NumPy float32 array "
                    "(world units along the unit view ray, inf where the ray hits nothing), or with "
                    "`mode=jumps` the traversal steps per ray as int32. A raw frame casts camera rays only; "
                    "`jpeg` and `webp`: the image, lossy at `quality` (webp keeps a transparent frame's alpha "
                    "exactly)",
    )
    quality: Int = Field(default=engine.DEFAULT_QUALITY, ge=1, le=100,
                         description="quality of a `jpeg` or `webp` frame, 1..100 (higher: larger and closer to "
                                     "the png); ignored by png and npy")

    @model_validator(mode="after")
    def _alpha_format(self) -> "FrameFormat":
        if self.format == "jpeg" and getattr(self, "background", None) == TRANSPARENT:
            raise ValueError("background, format: JPEG has no alpha channel; a transparent frame is png or webp")
        return self

    @property
    def transparent(self) -> bool:
        """Whether the frame has an alpha channel (``background=transparent``)."""
        return getattr(self, "background", None) == TRANSPARENT


class FrameDeadline(BaseModel):
    """A frame's deadline: what the server may lower to answer within it (``service.costmodel``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    # the bounds on the integer itself: on the Optional, the document would not state them
    deadline_ms: Annotated[int, Ge(MIN_DEADLINE_MS), Le(MAX_DEADLINE_MS), BeforeValidator(_integral)] | None = Field(
        default=None,
        description=f"answer within this many milliseconds ({MIN_DEADLINE_MS}..{MAX_DEADLINE_MS}) of the server's "
                    "time, the wait for a render slot included: the server renders the finest level "
                    "(`resolution`, `resolution`/2, ... down to " f"{MIN_RESOLUTION}" ") of the mesh's finest grid "
                    "that its cost model, fitted from the frames it measured, predicts within what is left of the "
                    "deadline (the coarsest before it has measured any such frame), and says what it gave in "
                    "`X-Resolution`, `X-Deadline-Met` and the other `X-Deadline-*` headers; the bytes are those of "
                    "the same request without a deadline at that resolution (and its ETag theirs), but the "
                    "answer is `no-cache`: the next may be finer. Left out: the frame asked for, however long it "
                    "takes")
    deadline_effects: bool = Field(
        default=False,
        description="with `deadline_ms`: the server may also lower `samples` to 1 and `ao` (down to 1 ray, never "
                    "off) at a level before it takes a coarser one (`X-Samples`, `X-AO-Rays` say what it used); "
                    "false (the default): only the resolution is lowered; without `deadline_ms`, ignored")


class FrameSurface(BaseModel):
    """What a frame's rays hit: a frame's field, not the stats' (whose answer does not depend on it)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    surface: Surface = Field(
        default="voxel",
        description="what a ray hits: `voxel` (the first occupied voxel's box, the exact voxel answer) or "
                    "`contour` (the voxel's conservative contour: the part of its box between two parallel "
                    "planes around the mesh inside it; never a miss nor later than the mesh). The depth of "
                    "`format=npy` and `mode=depth` follow it. A contour frame needs the grid voxelized with its "
                    "contours: a grid stored without them (by an earlier release) or coarsened from a finer one "
                    "is voxelized again at `resolution` (`X-Grid-Source: voxelized`)")


#: the example of a frame's JSON body
_FRAME_EXAMPLE = {
    "structure": "k3tree", "resolution": 128, "width": 320, "height": 240,
    "lights": [{"direction": [-1, -2, -1], "shadows": True},
               {"position": [0.3, 0.4, 0.3], "intensity": 0.5}],
    "ambient": 0.2, "ao": 8, "ao_radius": 6, "smooth": True, "fog": 0.5,
    "background": [255, 255, 255], "color": [200, 200, 210],
}


class BatchFrame(FrameFormat, SceneParams, FrameSurface, FrameParams):
    """One frame of ``POST /meshes/{id}/frames``: a ``POST /frame`` body but its deadline (a batch
    renders every frame as asked)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [_FRAME_EXAMPLE]})


class FrameRequest(FrameDeadline, FrameFormat, SceneParams, FrameSurface, FrameParams):
    """The body of ``POST /meshes/{id}/frame``: the camera fields of the GET query (vectors as
    lists of three numbers), the scene and the format, as one flat JSON object. Every field is optional."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [_FRAME_EXAMPLE]})


class FrameQuery(FrameDeadline, FrameFormat, SceneQuery, FrameSurface, FrameParams):
    """The query string of ``GET /meshes/{id}/frame``: the POST body's fields, lights written apart."""

    def request(self) -> FrameRequest:
        """The same frame as a POST body asks for it."""
        fields = {name: getattr(self, name) for name in FrameRequest.model_fields if name != "lights"}
        return FrameRequest(**fields, lights=self.lights())


class StatsQuery(BaseModel):
    """What ``GET /meshes/{id}/stats`` takes besides a frame's parameters."""

    model_config = ConfigDict(extra="forbid", strict=True)

    levels: bool = Field(default=False, description="`true`: also every level of the build at `resolution` "
                                                    f"(resolution / 2 down to {MIN_RESOLUTION}), each coarsened "
                                                    "from that one grid (exact, not voxelized again), in `levels`")


@dataclass(frozen=True)
class FrameSchemas:
    """The frame models of one app, with its resolution cap (``VOXCAST_MAX_RESOLUTION``).

    The OpenAPI schema is built from the models the routes name, so an app's cap must be
    in its own model classes: each is a subclass whose ``resolution`` field stops at the cap.
    """

    params: type[FrameParams]    # GET /stats
    query: type[FrameQuery]      # GET /frame
    request: type[FrameRequest]  # POST /frame
    batch: type[BatchFrame]      # each frame of POST /frames

    @classmethod
    def capped(cls, max_resolution: int) -> "FrameSchemas":
        def cap(model):
            return create_model(model.__name__, __base__=model, __module__=__name__,
                                resolution=(Int, resolution_field(max_resolution)))
        return cls(cap(FrameParams), cap(FrameQuery), cap(FrameRequest), cap(BatchFrame))
