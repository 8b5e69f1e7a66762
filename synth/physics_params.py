"""The settings of a drop (:mod:`synth.physics`): :class:`PhysicsParams` (the ``physics`` section of a scene config)
and :class:`Workspace` (the table or bin), frozen and checked by :mod:`synth.params` (every message names
``physics.<key>`` or ``workspace.<key>``, the value and what is allowed). A new physics setting is a field of
:class:`PhysicsParams` with its allowed values as field metadata.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from synth.errors import UserError
from synth.params import param_choice, param_pair, param_range, params_from_dict, validate_dataclass

PLACEMENTS = ("random", "upright", "upright_z", "crowded", "crowded_z")  # PhysicsParams.placement
CROWDED = ("crowded", "crowded_z")  # packed close together at the centre (synth.crowding)
CROWDING_ORDERS = ("random", "visibility")  # PhysicsParams.crowding_order
# upright placements and the object axis each stands on (synth.drop_geometry.UP_AXES)
PLACEMENT_UP = {"upright": "y", "upright_z": "z", "crowded": "y", "crowded_z": "z"}


@dataclass(frozen=True)
class PhysicsParams:
    """Drop simulation settings (validated on construction; SI units).

    Attributes
    ----------
    timestep
        integration step, seconds, in (0, 0.01].
    max_time_s
        simulated time limit, seconds, in (0, 600].
    lin_vel_tol
        an object is still when its linear speed is below this, m/s, in (0, 10].
    ang_vel_tol
        ... and its angular speed is below this, rad/s, in (0, 100].
    hold_time_s
        every object must stay still this long, seconds, in [0, max_time_s).
    friction
        sliding friction coefficient, in [0, 5].
    torsional_friction
        torsional friction, metres, in [0, 1].
    rolling_friction
        rolling friction, metres, in [0, 1].
    density_kg_m3
        object density when no masses are given, kg/m^3, in (0, 1e5].
    drop_height_m
        (low, high) height of each object's lowest bounding-sphere point above the
        workspace top at release, metres, 0 <= low <= high <= 10.
    drop_xy_fraction
        bounding-sphere centres are released over the central ``drop_xy_fraction`` of the footprint
        (per axis, and never closer to the edge than their radius), in [0, 1]; objects released near
        the edge tend to bounce off.
    removal_margin_m
        an object whose centre of mass falls below z = -removal_margin_m is removed,
        metres, in (0, 10].
    check_every_steps
        rest and blow-up checks run every this many steps, in [1, 1000].
    blowup_speed_m_s
        a kept object faster than this (m/s) counts as a blow-up, in (0, 1e4].
    placement
        release orientations: ``'random'`` (uniform over SO(3), the default) or ``'upright'`` (the
        object's +y axis, the NOCS "up", along the world table normal +z, a uniform random yaw about it,
        then tilted by ``upright_tilt_deg`` about a random horizontal axis), or ``'upright_z'`` (the same
        with the object's +z up, as BOP's LINEMOD-family models stand), or ``'crowded'`` / ``'crowded_z'``
        (oriented as ``'upright'`` / ``'upright_z'``, packed close together at the workspace centre,
        ``cluster_gap_m`` apart: :mod:`synth.crowding`); one of :data:`PLACEMENTS`.
        With an upright or crowded placement the ``drop_height_m`` band is the height of the object's *lowest vertex*
        (not of its bounding sphere) above z = 0, so a low band releases it just above the table.
    cluster_gap_m
        (low, high) clearance between neighbouring footprints of a crowded release, metres, drawn once per
        scene, 0 <= low <= high <= 1 (ignored unless ``placement`` is crowded): the packing's knob.
    scatter_fraction
        crowded placement: the probability, per annotated target, that it stands apart from the cluster, as real
        LM-O's eggbox stands at the marker board's corner; 0 (the default) draws nothing, in [0, 1].
    scatter_gap_m
        (low, high) clearance of a target set apart from every footprint placed before it, metres, drawn per
        scattered target, 0 <= low <= high <= 1.
    scatter_on
        crowded placement: obj_ids (each >= 1) of the targets that always stand apart: they take their places
        last, each at a ``scatter_gap_m`` clearance from the footprints placed before it, at the cluster's edge (as
        real LM-O's eggbox, its toy car on it, stands at the marker board's corner); empty (the default): none.
    stack_fraction
        crowded placement: the probability, per unannotated object (distractor), that it is released on top of
        a target drawn uniformly, centred over it, instead of in the middle of the cluster, as real LM-O's toy
        car rests on its eggbox; MuJoCo settles it there or lets it slide off. 0 (the default) draws nothing,
        in [0, 1].
    stack_on
        obj_ids (each >= 1) of the targets a stacked distractor is released on (as real LM-O's toy car always
        rests on its eggbox, obj_id 10); empty (the default): any target. A scene that holds none of them
        stacks on any target.
    stack_models
        names of built-in extra models (``synth/assets/manifest.yaml`` ``extras``, e.g. ``toy_car``) that every
        scene of a crowded placement adds as unannotated objects, each released on a target as a stacked
        distractor is (on a ``stack_on`` target when the scene holds one, under ``crowding_order: visibility`` the
        least visible such target, else the first in placement order), as real LM-O's red toy car lies on its
        eggbox in every frame. They keep their own colours (no ``textures`` look); a config with none (the
        default) draws as before.
    crowding_order
        crowded placement: the order the targets take their places in, ``'random'`` (the default) or
        ``'visibility'``: each target draws an aimed visibility from the real ``visib_fract`` of its object in
        ``objects.from_dataset``'s ground truth (required then), and the least visible take their places first,
        next to the middle; stacked distractors go on the least visible targets (:mod:`synth.crowding`).
    upright_tilt_deg
        (low, high) tilt of an upright release, degrees, drawn uniformly, 0 <= low <= high <= 90
        (ignored for ``'random'``).
    max_hull_vertices
        0 (the default): MuJoCo uses every vertex of each convex part. N >= 4: MuJoCo's ``maxhullvert``,
        qhull stops after N hull vertices (its incremental insertion takes the farthest points first),
        so a part is collided as a hull of at most N of its vertices, which lies inside the full hull.
        Scanned meshes have hulls of 800-2400 vertices; at N = 128 the LM-O models compile 5x faster
        and a resting object's full hull dips at most about 0.5 mm into the table (measured).
    """

    timestep: float = field(default=0.002, metadata=param_range(0.0, 0.01, open_lo=True))
    max_time_s: float = field(default=4.0, metadata=param_range(0.0, 600.0, open_lo=True))
    lin_vel_tol: float = field(default=0.005, metadata=param_range(0.0, 10.0, open_lo=True))
    ang_vel_tol: float = field(default=0.05, metadata=param_range(0.0, 100.0, open_lo=True))
    hold_time_s: float = field(default=0.2, metadata=param_range(0.0))  # and < max_time_s (__post_init__)
    friction: float = field(default=0.8, metadata=param_range(0.0, 5.0))
    torsional_friction: float = field(default=0.005, metadata=param_range(0.0, 1.0))
    rolling_friction: float = field(default=0.0003, metadata=param_range(0.0, 1.0))
    density_kg_m3: float = field(default=500.0, metadata=param_range(0.0, 1e5, open_lo=True))
    drop_height_m: tuple[float, float] = field(default=(0.05, 0.4), metadata=param_pair(0.0, 10.0, ordered=True))
    drop_xy_fraction: float = field(default=0.8, metadata=param_range(0.0, 1.0))
    removal_margin_m: float = field(default=0.05, metadata=param_range(0.0, 10.0, open_lo=True))
    check_every_steps: int = field(default=5, metadata=param_range(1, 1000))
    blowup_speed_m_s: float = field(default=100.0, metadata=param_range(0.0, 1e4, open_lo=True))
    placement: str = field(default="random", metadata=param_choice(*PLACEMENTS))
    upright_tilt_deg: tuple[float, float] = field(default=(0.0, 3.0), metadata=param_pair(0.0, 90.0, ordered=True))
    max_hull_vertices: int = field(default=0, metadata=param_range(0, 100_000))
    cluster_gap_m: tuple[float, float] = field(default=(0.0, 0.01), metadata=param_pair(0.0, 1.0, ordered=True))
    scatter_fraction: float = field(default=0.0, metadata=param_range(0.0, 1.0))
    scatter_gap_m: tuple[float, float] = field(default=(0.03, 0.1), metadata=param_pair(0.0, 1.0, ordered=True))
    scatter_on: tuple[int, ...] = field(default=(), metadata=param_range(1))
    stack_fraction: float = field(default=0.0, metadata=param_range(0.0, 1.0))
    stack_on: tuple[int, ...] = field(default=(), metadata=param_range(1))
    stack_models: tuple[str, ...] = ()
    crowding_order: str = field(default="random", metadata=param_choice(*CROWDING_ORDERS))

    def __post_init__(self) -> None:
        validate_dataclass(self, "physics")
        if 0 < self.max_hull_vertices < 4:
            raise UserError(f"physics.max_hull_vertices = {self.max_hull_vertices!r} is out of range; allowed: "
                             "0 (all hull vertices) or an integer >= 4")
        if self.hold_time_s >= self.max_time_s:
            raise UserError(f"physics.hold_time_s = {self.hold_time_s!r} is out of range; allowed: a number in "
                             f"[0.0, max_time_s) (max_time_s = {self.max_time_s!r})")
        if self.stack_models:
            from synth.assets.procedural import extra_names

            known = extra_names()  # reads the asset manifest: once, not per name
            if unknown := [n for n in self.stack_models if n not in known]:
                raise UserError(f"physics.stack_models: unknown models {unknown}; allowed: the built-in extra "
                                f"models {known}")

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> PhysicsParams:
        """Build from a config mapping (e.g. YAML); unknown keys raise UserError naming them."""
        return params_from_dict(cls, d, "physics")


@dataclass(frozen=True)
class Workspace:
    """Where objects are dropped. The top of the table / the bin floor is the plane z = 0.

    Attributes
    ----------
    kind
        'table' (a finite box top) or 'bin' (floor plus four walls).
    half_extent_xy
        (hx, hy) half size of the table top or of the bin's *inner* floor, metres,
        centred on the world origin, each in (0, 100].
    wall_height
        bin wall height above the floor, metres, in (0, 10] (ignored for 'table').
    wall_thickness
        bin wall thickness, metres, in (0, 1] (ignored for 'table').
    """

    kind: str = field(default="table", metadata=param_choice("table", "bin"))
    half_extent_xy: tuple[float, float] = field(default=(0.3, 0.3), metadata=param_pair(0.0, 100.0, open_lo=True))
    wall_height: float = field(default=0.15, metadata=param_range(0.0, 10.0, open_lo=True))
    wall_thickness: float = field(default=0.01, metadata=param_range(0.0, 1.0, open_lo=True))

    def __post_init__(self) -> None:
        validate_dataclass(self, "workspace")

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> Workspace:
        """Build from a config mapping (e.g. YAML); unknown keys raise UserError naming them."""
        return params_from_dict(cls, d, "workspace")


def check_workspace(workspace: Workspace, params: PhysicsParams) -> None:
    """UserError unless ``workspace`` is a :class:`Workspace` and ``params`` :class:`PhysicsParams`."""
    if not isinstance(workspace, Workspace):
        raise UserError(f"workspace must be a Workspace, got {type(workspace).__name__}")
    if not isinstance(params, PhysicsParams):
        raise UserError(f"params must be PhysicsParams, got {type(params).__name__}")
