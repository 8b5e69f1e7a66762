"""Scene configs: YAML files loaded into frozen dataclasses, validated on load.

Unknown keys and out-of-range values raise :class:`synth.errors.ConfigError` (a ``UserError``) whose message
names the key (dotted path), the value and what is allowed. The YAML itself (files and ``--set`` values) is
read by :mod:`synth.yaml_input`, which bounds its nesting and alias expansion. Library code never reads environment
variables; the CLI passes overrides (``--seed``, ``--split``, ``--set KEY=VALUE``) and the variables that
``${NAME}`` in string values expands from (``${BOP_PATH}``: the root of the user's BOP datasets) explicitly.

Lengths are metres, angles degrees *in the YAML* (named ``*_deg``) and radians in code.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from synth.bop import check_split_name
from synth.bop_images import max_depth_png_m
from synth.camera_config import (  # noqa: F401  (CAMERA_PRESETS, IntrinsicsConfig: re-exported)
    CAMERA_PRESETS,
    CameraConfig,
    CameraFromDatasetConfig,
    IntrinsicsConfig,
)
from synth.config_overrides import apply_sets, expand_variables
from synth.errors import ConfigError
from synth.geometry import DEFAULT_PIXEL_CENTER, FAR_PLANE_M, PIXEL_CENTERS
from synth.params import param_band, param_choice, param_range, params_from_dict, to_plain
from synth.variations import (  # noqa: F401  (re-exported: the factors, their values and their resolution)
    MAX_VARIATION_VALUES,
    VARIATION_FACTORS,
    VariationValue,
    parse_variations,
    resolve_variations,
)
from synth.yaml_input import read_yaml_file

if TYPE_CHECKING:  # annotations only: the owners are imported when a config is parsed
    from synth.background import BackgroundParams
    from synth.lighting import LightingConfig
    from synth.physics_params import PhysicsParams
    from synth.rgb_sensor import RgbSensor
    from synth.sensors import DepthSensor
    from synth.textures import TextureParams

EMPTY_CONFIG = "{path}: the config file is empty; write at least one key (an empty file would run every default)"


def _rng(lo: float | None = None, hi: float | None = None, *, strict_lo: bool = False):
    """Field metadata: numeric range check (applies to each element of a tuple); :mod:`synth.params`' format."""
    return param_range(lo, hi, open_lo=strict_lo)


_choice = param_choice


@dataclass(frozen=True)
class AssetsConfig:
    """Which object library the scene draws from (see :func:`synth.assets.load_library`)."""

    source: str = field(default="builtin", metadata=_choice("builtin", "bop", "category", "files"))
    path: str | None = None  # BOP models/ folder, or a folder/glob of mesh files for 'files'
    obj_ids: tuple[int, ...] | None = None
    categories: tuple[str, ...] | None = None
    instances_per_category: int = field(default=1, metadata=_rng(1, 10000))
    unit: str = field(default="mm", metadata=_choice("mm", "m", "cm"))
    seed: int = field(default=0, metadata=_rng(0))


@dataclass(frozen=True)
class DatasetSourceConfig:
    """A BOP dataset root (relative paths are relative to the config file) and split, e.g. ``${BOP_PATH}/lmo``."""

    path: str = ""
    split: str = "test"


@dataclass(frozen=True)
class ObjectsConfig:
    """How many library objects per scene: annotated targets and un-annotated distractors.

    ``from_dataset``: each scene's targets are the objects of one scene of that dataset, drawn uniformly
    (:mod:`synth.layout_fit`), instead of ``targets`` (then left out) library objects drawn at random.
    """

    targets: tuple[int, int] = field(default=(3, 3), metadata=param_band(0, 64))
    distractors: tuple[int, int] = field(default=(0, 0), metadata=param_band(0, 64))
    repeat_targets: bool = False  # allow the same object twice in one scene
    # absent from to_dict() when None, so configs without it keep their manifest bytes
    from_dataset: DatasetSourceConfig | None = field(default=None, metadata={"omit_if_none": True})


@dataclass(frozen=True)
class WorkspaceConfig:
    kind: str = field(default="table", metadata=_choice("table", "bin"))
    half_extent: tuple[float, float] = field(default=(0.25, 0.25), metadata=param_band(0.02, 10.0))
    wall_height: float = field(default=0.12, metadata=_rng(0.01, 2.0))
    color: tuple[float, float, float] = field(default=(0.55, 0.5, 0.45), metadata=_rng(0.0, 1.0))


@dataclass(frozen=True)
class AnnotationConfig:
    """Visibility tolerance (bop19 rule) and the point-wise label threshold (thesis 2.5.4), millimetres.

    ``pixel_center``: the pixel-centre convention of depth, masks and labels (:data:`synth.geometry.PIXEL_CENTERS`):
    ``opencv`` (pixel (col, row) is the ray through (u, v) = (col, row) of ``K``, the default) or
    ``bop_renderer`` (bop_toolkit's renderer: (col + 0.5, row + 0.5)). The manifest records it with the config;
    a manifest without it reads as ``bop_renderer``, the convention of configs from before the key, and
    ``synth.generate.config_hash`` leaves ``bop_renderer`` out so that those keep their hash.
    """

    visib_delta_mm: float = field(default=15.0, metadata=_rng(0.0, 1000.0, strict_lo=True))
    min_visib_fract: float = field(default=0.0, metadata=_rng(0.0, 1.0))
    label_epsilon_mm: float = field(default=8.0, metadata=_rng(0.0, 1000.0, strict_lo=True))
    pixel_center: str = field(default=DEFAULT_PIXEL_CENTER,
                              metadata=_choice(*PIXEL_CENTERS))


@dataclass(frozen=True)
class OutputConfig:
    """What is written and how it is encoded.

    ``rgb_png``: ``default`` (unset) encodes RGB PNGs with OpenCV's defaults (zlib level 3, adaptive row
    filters); ``fast`` with zlib level 1 and the SUB filter, as depth and label PNGs are: the same pixels,
    about 3x less encoding time, files about 7 % larger (lmo_real 640x480). ``exr_compression``: the
    ``depth_exr/`` codec (:data:`synth.bop.EXR_COMPRESSIONS`), all lossless: ``zip`` (unset, the default),
    ``htj2k`` (about half ZIP's encoding time and 20 % smaller files, read a little slower; it needs
    OpenEXR >= 3.4 to read) or ``none``. Both are left out of the manifest while unset, so configs from
    before them keep their bytes and config hash.
    """

    depth_scale: float = field(default=0.1, metadata=_rng(0.0, 100.0, strict_lo=True))
    rgb_format: str = field(default="png", metadata=_choice("png", "jpg"))
    write_exr: bool = True
    write_labels: bool = True  # labels/{im_id:06d}.png on the sensor depth
    rgb_png: str | None = field(default=None, metadata={**_choice("default", "fast"), "omit_if_none": True})
    exr_compression: str | None = field(default=None,
                                        metadata={**_choice("zip", "htj2k", "none"), "omit_if_none": True})


@dataclass(frozen=True)
class OcclusionConfig:
    """Occluder mode: distractors placed between the camera and one target to reach a visible-fraction band.

    ``band`` is the requested ``visib_fract`` range of the target (None: no occluders; a
    ``variations`` factor ``occlusion_band`` sets it per value). The search renders depth only,
    measures the target's bop19 visible fraction and adjusts the occluder for at most ``max_tries``
    renders; a frame that misses its band is written and recorded as a miss in scene_conditions.json.
    ``mode`` says where the occluder is: floating on the line of sight (the default) or standing on the support.
    """

    band: tuple[float, float] | None = field(default=None, metadata=param_band(0.0, 1.0))
    max_tries: int = field(default=12, metadata=_rng(1, 200))
    gap_m: float = field(default=0.02, metadata=_rng(0.0, 1.0))  # clearance occluder-target, bounding spheres
    min_target_visib: float = field(default=0.5, metadata=_rng(0.0, 1.0))  # targets eligible before occluding
    # 'floating' (None, the default): the occluder floats on the line of sight (synth.occlusion); 'supported': it
    # stands on the table or desk, at rest as MuJoCo settled it, clear of every object (synth.occlusion_supported)
    mode: str | None = field(default=None, metadata={**_choice("floating", "supported"), "omit_if_none": True})


@dataclass(frozen=True)
class SceneConfig:
    """A whole generation config (one YAML file)."""

    name: str = "unnamed"
    split: str = "train"
    seed: int = field(default=0, metadata=_rng(0))
    num_scenes: int = field(default=2, metadata=_rng(1, 10_000_000))
    frames_per_scene: int = field(default=2, metadata=_rng(1, 10_000))
    assets: AssetsConfig = field(default_factory=AssetsConfig)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    physics: Mapping[str, Any] = field(default_factory=dict)  # as written; parsed: sections.physics
    camera: CameraConfig = field(default_factory=CameraConfig)
    lighting: Mapping[str, Any] = field(default_factory=dict)  # as written; parsed: sections.lighting
    sensor: Mapping[str, Any] = field(default_factory=dict)  # as written; parsed: sections.depth_sensor, rgb_sensor
    annotation: AnnotationConfig = field(default_factory=AnnotationConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    # a colour: the RGB clear colour behind the table; a mapping: a room (parsed: sections.background)
    background: tuple[float, float, float] | Mapping[str, Any] = field(default=(0.3, 0.3, 0.3),
                                                                       metadata=_rng(0.0, 1.0))
    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)
    variations: Mapping[str, Any] = field(default_factory=dict)  # {factor, values}: see resolve_variations
    textures: Mapping[str, Any] | None = None  # parsed: sections.textures; None: no textures section

    @property
    def sections(self) -> SceneSections:
        """The sections their owners parse (physics, lighting, sensors, background, textures, variations), parsed
        by :func:`config_from_dict` (or on first use for a config built otherwise)."""
        sections = self.__dict__.get("_sections")
        if sections is None:
            sections = parse_sections(self)
            object.__setattr__(self, "_sections", sections)
        return sections

    def with_seed(self, seed: int) -> SceneConfig:
        """This config with another master ``seed`` (its parsed sections, which no seed enters, carried over)."""
        out = dataclasses.replace(self, seed=seed)
        if "_sections" in self.__dict__:
            object.__setattr__(out, "_sections", self.__dict__["_sections"])
        return out

    @property
    def num_values(self) -> int:
        """Values per view of the ``variations`` factor (1 without variations)."""
        return len(self.variations.get("values", ())) if self.variations else 1

    @property
    def images_per_scene(self) -> int:
        """Frames written per scene: ``frames_per_scene`` views x ``num_values``."""
        return self.frames_per_scene * self.num_values

    def to_dict(self) -> dict:
        """Plain-data form (tuples as lists), for manifests and round trips through :func:`config_from_dict`.

        Sections added after a format was in use are left out while unset, so a config without them keeps
        its manifest bytes and config hash.
        """
        out = to_plain(self)
        if out.get("textures") is None:
            del out["textures"]
        if "from_dataset" in out["objects"]:  # it replaces targets (config_from_dict refuses both)
            del out["objects"]["targets"]
        return out


@dataclass(frozen=True)
class SceneSections:
    """The sections of a :class:`SceneConfig` that their owners parse, parsed once (:func:`parse_sections`).

    The config keeps them as written (its manifest form, :meth:`SceneConfig.to_dict`); generation reads these.

    Attributes:
        physics: :class:`synth.physics.PhysicsParams` of ``physics``.
        lighting: :class:`synth.lighting.LightingConfig` of ``lighting``.
        depth_sensor: :class:`synth.sensors.DepthSensor` of ``sensor.depth`` (model 'none' without it).
        rgb_sensor: :class:`synth.rgb_sensor.RgbSensor` of ``sensor.rgb``, or None without it.
        background: :class:`synth.background.BackgroundParams` of a ``background`` room, or None (a colour).
        textures: :class:`synth.textures.TextureParams` of ``textures``, or None without it.
        variations: the resolved values of ``variations`` (one 'none' value without it).
    """

    physics: PhysicsParams
    lighting: LightingConfig
    depth_sensor: DepthSensor
    rgb_sensor: RgbSensor | None
    background: BackgroundParams | None
    textures: TextureParams | None
    variations: tuple[VariationValue, ...]


def config_from_dict(data: Mapping) -> SceneConfig:
    """Build and validate a :class:`SceneConfig` from a plain mapping (e.g. parsed YAML)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"a scene config must be a mapping at the top level, got {type(data).__name__}")
    cfg = params_from_dict(SceneConfig, data, "")
    try:
        check_split_name(cfg.split)
    except ValueError as e:
        raise ConfigError(f"split: {e}") from None
    cfg.camera.intrinsics.resolve()  # fail early on inconsistent intrinsics
    if cfg.camera.from_dataset is not None and not cfg.camera.from_dataset.path:
        raise ConfigError("camera.from_dataset.path: missing; allowed: a BOP dataset root (e.g. the LM-O folder)")
    _check_objects_from_dataset(cfg.objects, data.get("objects"))
    lo, hi = cfg.objects.targets
    if hi == 0 and cfg.objects.distractors[1] == 0 and cfg.objects.from_dataset is None:
        raise ConfigError("objects: zero objects per scene (targets and distractors are both 0); allowed: >= 1")
    _check_assets(cfg.assets)
    _check_depth_scale(cfg)
    object.__setattr__(cfg, "_sections", parse_sections(cfg))  # once, here: every consumer reads cfg.sections
    placement = cfg.sections.physics.placement
    if placement in ("crowded", "crowded_z") and cfg.workspace.kind != "table":
        raise ConfigError(f"physics.placement = {placement!r} with workspace.kind = {cfg.workspace.kind!r}: a crowded "
                          "placement packs the objects at the centre of a table and does not keep them off bin walls; "
                          "allowed: workspace.kind 'table', or another placement")
    if cfg.sections.physics.crowding_order == "visibility" and (
            placement not in ("crowded", "crowded_z") or cfg.objects.from_dataset is None):
        raise ConfigError(f"physics.crowding_order = 'visibility' with physics.placement = {placement!r} and "
                          f"objects.from_dataset {'unset' if cfg.objects.from_dataset is None else 'set'}: the "
                          "targets are ordered by the real visibility of their objects in a crowded placement; "
                          "allowed: a crowded placement with objects.from_dataset, or crowding_order 'random'")
    if (cfg.camera.aim_views or 1) > 1 and cfg.sections.physics.crowding_order != "visibility":
        raise ConfigError(f"camera.aim_views = {cfg.camera.aim_views} with physics.crowding_order = "
                          f"{cfg.sections.physics.crowding_order!r}: the views are chosen for the targets' aimed "
                          "visibility, which only the visibility order draws; allowed: crowding_order 'visibility' "
                          "(a crowded placement with objects.from_dataset), or aim_views 1 or unset")
    if cfg.sections.physics.stack_models and placement not in ("crowded", "crowded_z"):
        raise ConfigError(f"physics.stack_models = {list(cfg.sections.physics.stack_models)} with physics.placement = "
                          f"{placement!r}: they are released on a target of a crowded placement; allowed: "
                          "placement 'crowded' or 'crowded_z', or no stack_models")
    return cfg


def _check_objects_from_dataset(objects: ObjectsConfig, raw: object) -> None:
    """ConfigError for an ``objects.from_dataset`` without a path, or beside the ``targets`` it replaces."""
    fd = objects.from_dataset
    if fd is None:
        return
    if not fd.path:
        raise ConfigError("objects.from_dataset.path: missing; allowed: a BOP dataset root (e.g. the LM-O folder)")
    if isinstance(raw, Mapping) and "targets" in raw:
        raise ConfigError(f"objects.targets = {to_plain(objects.targets)} beside objects.from_dataset (which draws "
                          "the targets from the dataset's scenes); allowed: one of the two")


# Which assets.source reads each key of the assets section (a key set for another source would be ignored).
ASSET_KEY_SOURCES: dict[str, tuple[str, ...]] = {
    "path": ("bop", "files"),
    "obj_ids": ("builtin", "bop", "files"),
    "categories": ("category",),
    "instances_per_category": ("category",),
    "unit": ("files",),
    "seed": ("category",),
}
IGNORED_ASSET_KEY = (
    "assets.{key} = {value!r} is not used by assets.source {source!r} (it would be ignored); {key} is read by "
    "source {users}: set assets.source to {first}{hint}, or leave assets.{key} out"
)


def _check_assets(a: AssetsConfig) -> None:
    """ConfigError for a key of the ``assets`` section that its ``source`` does not read (``--set assets.path=...``
    with the builtin source used to be ignored without a word)."""
    defaults = AssetsConfig()
    for key, sources in ASSET_KEY_SOURCES.items():
        value = getattr(a, key)
        if a.source in sources or value == getattr(defaults, key):
            continue
        hint = " (a BOP models/ folder) or files (mesh files)" if key == "path" else ""
        raise ConfigError(IGNORED_ASSET_KEY.format(key=key, value=to_plain(value), source=a.source,
                                                   users=" or ".join(map(repr, sources)), first=sources[0],
                                                   hint=hint))


DEPTH_SCALE_TOO_SMALL = (
    "output.depth_scale = {ds!r}: a uint16 depth PNG then holds depths up to {max_m:.4g} m, but this scene's "
    "depths reach about {reach:.3g} m (camera.distance up to {dist:g} m, plus camera.lookat_jitter and the "
    "workspace's half diagonal); allowed: depth_scale >= {need:.3g} (mm per unit; BOP's usual 0.1 holds 6.5 m)"
)


BEYOND_FAR_PLANE = (
    "camera.distance = {dist}: the objects at the look-at point lie up to {reach:.3g} m from the camera (plus "
    "camera.lookat_jitter), beyond the {far:g} m the renderer draws (its far plane), so frames would show none of "
    "them; allowed: camera.distance up to {allowed:.3g} m"
)


def _check_depth_scale(cfg: SceneConfig) -> None:
    """ConfigError when ``output.depth_scale`` cannot encode the depths this config's camera certainly sees, or the
    renderer's far plane (:data:`synth.geometry.FAR_PLANE_M`) would cut them off.

    The look-at point on the table lies ``camera.distance`` away along the optical axis, and the table reaches
    its half diagonal beyond it: a scale whose uint16 maximum is below that fails in the first scenes, after
    rendering. (A room may reach farther; :mod:`synth.scene_builder` names the key when a frame exceeds it.)
    ``camera.from_dataset`` draws distances from a dataset, read later: not checked here.
    """
    if cfg.camera.from_dataset is not None:
        return
    dist = float(cfg.camera.distance[1])
    jitter = float(cfg.camera.lookat_jitter)
    if dist + jitter > FAR_PLANE_M:
        raise ConfigError(BEYOND_FAR_PLANE.format(dist=list(cfg.camera.distance), reach=dist + jitter, far=FAR_PLANE_M,
                                                  allowed=FAR_PLANE_M - jitter))
    reach = dist + jitter + math.hypot(*cfg.workspace.half_extent)
    ds = cfg.output.depth_scale
    if max_depth_png_m(ds) < reach:
        need = reach / max_depth_png_m(1.0)
        raise ConfigError(DEPTH_SCALE_TOO_SMALL.format(ds=ds, max_m=max_depth_png_m(ds), reach=reach, dist=dist,
                                                       need=need))


def parse_sections(cfg: SceneConfig) -> SceneSections:
    """Let the owners of the ``physics``, ``lighting``, ``background``, ``textures``, ``sensor`` and ``variations``
    sections parse them (in that order; each error names its section)."""
    from synth import lighting, sensors
    from synth.physics_params import PhysicsParams

    try:
        physics = PhysicsParams.from_dict(dict(cfg.physics))
    except ValueError as e:  # synth.params' messages name the section ("physics.<key> = ...")
        raise ConfigError(str(e)) from None
    try:
        light = lighting.LightingConfig.from_dict(dict(cfg.lighting))
    except ValueError as e:
        raise ConfigError(f"lighting: {e}") from None
    background = textures = None
    if isinstance(cfg.background, Mapping) or cfg.textures is not None:
        from synth.background import BackgroundParams
        from synth.textures import TextureParams

        try:
            if isinstance(cfg.background, Mapping):
                background = BackgroundParams.from_dict(to_plain(cfg.background))
            if cfg.textures is not None:
                textures = TextureParams.from_dict(to_plain(cfg.textures))
        except ValueError as e:  # synth.params' messages name the section ("background.<key> = ...")
            raise ConfigError(str(e)) from None
        front, hx = background and background.desk_front_m, float(cfg.workspace.half_extent[0])
        if front and front[0] < hx:
            raise ConfigError(f"background.desk_front_m = {list(front)}: the desk's front edge must lie at least "
                              f"workspace.half_extent along x ({hx} m) from the centre, or the physics table would "
                              "reach past the desk")
    try:
        depth_sensor, rgb_sensor = sensors.sensors_from_config(to_plain(cfg.sensor))
    except ValueError as e:
        raise ConfigError(f"sensor: {e}") from None
    return SceneSections(physics=physics, lighting=light, depth_sensor=depth_sensor, rgb_sensor=rgb_sensor,
                         background=background, textures=textures, variations=tuple(parse_variations(cfg)))


def read_config_data(path: str | Path) -> dict:
    """The YAML mapping of a config file, unvalidated (``ConfigError`` naming the file when it is not one)."""
    path = Path(path)
    data = read_yaml_file(path, "config file")
    if data is None or data == {}:  # empty, only comments, or "{}"
        raise ConfigError(EMPTY_CONFIG.format(path=path))
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: a scene config must be a mapping at the top level")
    return dict(data)


def load_config(
    path: str | Path,
    overrides: Mapping[str, Any] | None = None,
    sets: Sequence[str] = (),
    variables: Mapping[str, str] | None = None,
) -> SceneConfig:
    """Load and validate a YAML scene config.

    Args:
        path: the YAML file.
        overrides: top-level keys to replace (e.g. ``{'seed': 3, 'split': 'test'}``; None values are ignored).
        sets: ``KEY=VALUE`` overrides of any (dotted) key, applied before ``overrides`` (see :func:`apply_sets`).
        variables: what ``${NAME}`` in string values expands from (the CLI passes the environment;
            None: no variables, so a config that uses one is refused with a message naming it).
    """
    path = Path(path)
    data = read_config_data(path)
    try:
        data = apply_sets(data, sets)
        for k, v in (overrides or {}).items():
            if v is not None:
                data[k] = v
        data = expand_variables(data, variables)
        return config_from_dict(data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
