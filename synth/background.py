"""Background geometry: a room (floor, walls, ceiling) around a desk that carries the workspace, plus clutter.

The ``background`` section of a scene config (:class:`BackgroundParams`, checked by :mod:`synth.params`)
describes ranges; :func:`build_background` draws one room from a scene's 'background' stream. Everything
built here is un-annotated geometry: the renderer draws it with label 0, so it occludes and is occluded
like the objects, is absent from every mask and labelled 0 in ``labels/``, and counts as an occluder in
``visib_fract`` (it is in the rendered depth). By default it never enters physics: clutter stands on the
desk outside the workspace or on the floor, upright, so it cannot touch the dropped objects. With
``clutter_physics: true`` the desk clutter is dropped with MuJoCo before the targets
(:func:`clutter_bodies`, :func:`desk_supports`, :func:`settle_clutter`): it is released a few millimetres
above its place and settles on the desk ring (toppling, leaning on other clutter, or falling off, then it is
left out); the targets then drop with the settled clutter as static obstacles they can hit and lean on.

World frame as in :mod:`synth.sampling`: z up, workspace centred on the origin, table top at z = 0;
metres. Meshes come back in the world frame with baked per-vertex colours (:mod:`synth.textures`) and
per-surface material factors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from synth.linalg import matmul, norm, vertex_normals
from synth.params import param_pair, param_range, params_from_dict, validate_dataclass
from synth.room_geometry import (  # noqa: F401  (grid_box, grid_quad: re-exported)
    UNCUT,
    BackgroundMesh,
    box_arrays,
    grid_arrays,
    grid_box,
    grid_quad,
    merge_grids,
    yaw_mesh,
    yaw_surface,
)
from synth.textures import TextureParams, TextureSource, bake_planar

# Shapes of procedural clutter; distractor meshes come from the builder's distractor library.
CLUTTER_SHAPES = ("box", "cylinder", "sphere", "cone")
CAMERA_CLEARANCE_M = 0.25  # walls stay at least this far beyond the farthest camera position


@dataclass(frozen=True)
class BackgroundParams:
    """The ``background`` section: room, desk and clutter ranges (metres).

    Attributes
    ----------
    wall_distance_m : (low, high) distance from the workspace centre to each of the four walls, drawn per
        wall and raised where needed so that every camera stays inside the room.
    table_height_m : (low, high) height of the desk top above the floor.
    wall_height_m : (low, high) height of the walls (and ceiling) above the floor.
    ceiling : close the room with a ceiling.
    desk_margin_m : (low, high) how far the desk extends beyond the workspace on each side.
    desk_front_m : (low, high) or None: the desk's front edge, on the +x side (where ``camera.azimuth_deg`` 0
        stands), at a distance drawn in this band from the workspace centre instead of a ``desk_margin_m``
        beyond the workspace; at least the workspace's half extent along x (the physics table stays on the desk).
        Real LM-O's desk ends 0.37 m in front of its objects, its cameras on that side (benchmarks.desk_edge).
    desk_clutter : at most this many objects stand on the desk outside the workspace (drawn in [half, all]).
    floor_clutter : at most this many larger objects (boxes, cabinets) stand on the floor.
    clutter_size_m : (low, high) size of desk clutter (the largest dimension).
    distractor_prob : probability that a desk clutter item is a distractor mesh rather than a shape.
    grid_m : vertex spacing of floor, walls and ceiling (textures are baked per vertex).
    desk_grid_m : vertex spacing of the desk top.
    clutter_physics : drop the desk clutter with MuJoCo before the targets (a desk ring around the workspace
        holds it up; the targets then meet it as static obstacles), instead of standing it upright unsimulated.
    desk_fine_reach_m : 0: the whole desk top has vertices ``desk_grid_m`` apart; > 0: only within this distance
        of the workspace centre (along x and y), 4 times farther apart beyond (a desk that fills the view, at a
        third of the triangles).
    clutter_reach_m : 0: desk clutter stands anywhere on the desk ring; > 0: within this distance of the
        workspace's edge (dense around the objects on a desk that fills the view).
    flat_items : at most this many papers, boards and printed patterns lie flat on the desk (drawn in [half, all];
        :mod:`synth.desk`), anywhere within ``flat_reach_m`` of the workspace centre (under the targets too).
    flat_size_m : (low, high) long side of a flat item.
    flat_reach_m : flat items' centres stay within this distance of the workspace centre along x and y.
    marker_board_m : side of a marker board (white, a ring of black square markers, as in LM-O) under the
        workspace; 0: none.
    color_jitter : without a ``textures`` section, surfaces get plain random colours; this scales their
        noise (0: flat).
    """

    wall_distance_m: tuple[float, float] = field(default=(1.6, 3.0), metadata=param_pair(0.3, 50.0, ordered=True))
    table_height_m: tuple[float, float] = field(default=(0.7, 0.8), metadata=param_pair(0.05, 5.0, ordered=True))
    wall_height_m: tuple[float, float] = field(default=(2.4, 3.0), metadata=param_pair(0.5, 20.0, ordered=True))
    ceiling: bool = True
    desk_margin_m: tuple[float, float] = field(default=(0.1, 0.6), metadata=param_pair(0.0, 10.0, ordered=True))
    desk_front_m: tuple[float, float] | None = field(
        default=None, metadata={**param_pair(0.0, 10.0, ordered=True), "omit_if_none": True})
    desk_clutter: int = field(default=8, metadata=param_range(0, 200))
    floor_clutter: int = field(default=4, metadata=param_range(0, 200))
    clutter_size_m: tuple[float, float] = field(default=(0.05, 0.25), metadata=param_pair(0.005, 2.0, ordered=True))
    distractor_prob: float = field(default=0.4, metadata=param_range(0.0, 1.0))
    grid_m: float = field(default=0.08, metadata=param_range(0.005, 1.0))
    desk_grid_m: float = field(default=0.015, metadata=param_range(0.002, 1.0))
    clutter_physics: bool = False
    color_jitter: float = field(default=1.0, metadata=param_range(0.0, 1.0))
    desk_fine_reach_m: float = field(default=0.0, metadata=param_range(0.0, 50.0))
    clutter_reach_m: float = field(default=0.0, metadata=param_range(0.0, 50.0))
    flat_items: int = field(default=0, metadata=param_range(0, 200))
    flat_size_m: tuple[float, float] = field(default=(0.15, 0.45), metadata=param_pair(0.01, 5.0, ordered=True))
    flat_reach_m: float = field(default=0.8, metadata=param_range(0.05, 50.0))
    marker_board_m: float = field(default=0.0, metadata=param_range(0.0, 5.0))

    def __post_init__(self) -> None:
        validate_dataclass(self, "background")

    @classmethod
    def from_dict(cls, data) -> BackgroundParams:
        return params_from_dict(cls, data, "background")


@dataclass(frozen=True)
class Background:
    """What :func:`build_background` built: meshes (world frame) and a JSON-ready record."""

    meshes: tuple[BackgroundMesh, ...]
    record: dict
    replaces_workspace: bool  # the desk top is the table: do not draw the workspace mesh


# ------------------------------------------------------------------ geometry helpers


def _fine(mesh: trimesh.Trimesh, spacing: float) -> trimesh.Trimesh:
    """Subdivide ``mesh`` until every edge is below ``spacing`` (so a baked texture shows)."""
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=spacing, max_iter=6)
    return trimesh.Trimesh(v, f, vertex_normals=vertex_normals(v, f), process=False)  # not trimesh's: CPU-free bits


def _shape(kind: str, size: float, rng: np.random.Generator) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """A procedural clutter shape standing on z = 0, centred on the z axis, largest dimension ``size``, and its
    uncut copy (:attr:`BackgroundMesh.shadow`)."""
    if kind == "box":
        ext = size * rng.uniform(0.3, 1.0, size=3)
        ext[int(rng.integers(3))] = size
        lo, hi = -ext / 2 * np.array([1, 1, 0]), ext * np.array([0.5, 0.5, 1])
        return grid_box(lo, hi, max(size / 12, 0.005)), grid_box(lo, hi, UNCUT)
    if kind == "cylinder":
        r = size * rng.uniform(0.15, 0.5)
        h = size if 2 * r < size else rng.uniform(0.3, 1.0) * size
        m = trimesh.creation.cylinder(radius=r, height=h, sections=24)
        m.apply_translation((0, 0, h / 2))
    elif kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=size / 2)
        m.apply_translation((0, 0, size / 2))
    else:  # cone
        r = size * rng.uniform(0.2, 0.5)
        m = trimesh.creation.cone(radius=r, height=size, sections=24)
    m = trimesh.Trimesh(m.vertices[m.faces].reshape(-1, 3), np.arange(3 * len(m.faces)).reshape(-1, 3),
                        process=False)  # unshared vertices: flat facets, one texture sample per corner
    return _fine(m, max(size / 10, 0.005)), m


# ------------------------------------------------------------------ drawing one room


def camera_reach(camera_cfg) -> tuple[float, float]:
    """(horizontal, vertical) farthest camera position from the workspace centre for a ``camera`` section, m."""
    d = float(camera_cfg.distance[1])
    e_lo, e_hi = (math.radians(x) for x in camera_cfg.elevation_deg)
    j = float(camera_cfg.lookat_jitter)
    return d * math.cos(max(0.0, e_lo)) + j * math.sqrt(2), d * math.sin(min(math.pi / 2, e_hi)) + 0.5 * j


@dataclass
class _Painter:
    """Textures and materials of one scene's surfaces, drawn in a fixed order from one stream."""

    rng: np.random.Generator
    source: TextureSource | None
    tex_params: TextureParams
    color_jitter: float
    surfaces: dict = field(default_factory=dict)

    def paint(self, name: str, mesh: trimesh.Trimesh, tile_m: tuple[float, float],
              shadow: trimesh.Trimesh | None = None) -> BackgroundMesh:
        rng = self.rng
        if self.source is not None:
            tex, rec = self.source.draw(rng)
        else:  # plain random colour with a little noise
            from synth.textures import procedural_texture

            tex, rec = procedural_texture("plain", rng), {"kind": "plain"}
            if self.color_jitter < 1.0:
                mean = tex.reshape(-1, 3).mean(axis=0)
                tex = (mean + (tex - mean) * self.color_jitter).astype(np.float32)
        tile = float(rng.uniform(*tile_m))
        offset, rot = rng.random(2), float(rng.uniform(0, 2 * np.pi))
        colors = bake_planar(mesh.vertices, mesh.vertex_normals, tex, tile, offset, rot)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colors)
        metallic = float(rng.uniform(*self.tex_params.metallic))
        roughness = float(rng.uniform(*self.tex_params.roughness))
        self.surfaces[name] = {**rec, "tile_m": tile, "metallic": metallic, "roughness": roughness}
        return BackgroundMesh(name, mesh, metallic, roughness, shadow)


def build_background(
    params: BackgroundParams,
    workspace,
    camera_cfg,
    rng: np.random.Generator,
    textures: TextureParams | None = None,
    texture_source: TextureSource | None = None,
    distractors: list | None = None,
    target_colors: np.ndarray | None = None,
) -> Background:
    """Draw one room around the workspace.

    Parameters
    ----------
    params : the ``background`` section.
    workspace : the config's ``workspace`` section (kind, half_extent); the desk carries it.
    camera_cfg : the config's ``camera`` section: walls are kept beyond its farthest camera position.
    rng : the scene's 'background' stream (every draw of this function comes from it, in a fixed order).
    textures : the ``textures`` section (None: plain random colours and default material ranges).
    texture_source : draws textures for ``textures`` (images cached across scenes); built when None.
    distractors : :class:`synth.assets.ObjectModel` pool for mesh clutter (None or empty: shapes only).
    target_colors : (M, 3) uint8 vertex colours of the targets, for ``textures.target_color_clutter``.

    Returns
    -------
    :class:`Background`: world-frame meshes (label 0 geometry) and the record for scene_conditions.json.
    """
    tex_params = textures if textures is not None else TextureParams()
    if textures is not None and texture_source is None:
        texture_source = TextureSource(tex_params)
    painter = _Painter(rng, texture_source if textures is not None else None, tex_params, params.color_jitter)
    reach_xy, reach_z = camera_reach(camera_cfg)
    hx, hy = (float(x) for x in workspace.half_extent)
    meshes, walls, table_h, wall_h = _room(params, rng, painter, reach_xy + CAMERA_CLEARANCE_M, reach_z)
    x0, x1, y0, y1 = -walls[0], walls[1], -walls[2], walls[3]
    zf = -table_h
    # --- desk: top at z = 0 (a bin stands on it), margins drawn per side, four legs
    m = rng.uniform(*params.desk_margin_m, size=4)
    dx0, dx1 = max(-hx - m[0], x0 + 0.05), min(hx + m[1], x1 - 0.05)
    dy0, dy1 = max(-hy - m[2], y0 + 0.05), min(hy + m[3], y1 - 0.05)
    if params.desk_front_m is not None:  # the front edge at a drawn distance (one more draw, only then)
        dx1 = min(float(rng.uniform(*params.desk_front_m)), x1 - 0.05)
    top_z = -0.02 if workspace.kind == "bin" else 0.0
    th = 0.03
    from synth.desk import desk_slab, draw_desk_flats  # the desk top, and what lies flat on it

    desk, n_flat, face_z = desk_slab(params, rng, (dx0, dx1, dy0, dy1), top_z, th)
    uncut = grid_box((dx0, dy0, face_z - th), (dx1, dy1, face_z), UNCUT, skip_bottom=True)
    meshes.append(painter.paint("desk", desk, (0.2, 1.0), shadow=uncut))
    leg = 0.05
    legs = [merge_grids([
        part for lx in (dx0 + 0.03, dx1 - 0.03 - leg) for ly in (dy0 + 0.03, dy1 - 0.03 - leg)
        for part in box_arrays((lx, ly, zf), (lx + leg, ly + leg, top_z - th), spacing, skip_bottom=True)
    ]) for spacing in (0.05, UNCUT)]
    meshes.append(painter.paint("legs", legs[0], (0.2, 1.0), shadow=legs[1]))
    # --- clutter on the desk ring (outside the workspace) and on the floor (outside the desk)
    clutter: list[dict] = []
    if n_flat or params.marker_board_m:
        draw_desk_flats(params, rng, painter, (dx0, dx1, dy0, dy1), n_flat, top_z, meshes, clutter)
    _desk_clutter(params, rng, painter, list(distractors or []), texture_source, target_colors,
                  _clutter_ring(params, (dx0, dx1, dy0, dy1), (hx, hy)), (hx, hy), top_z, meshes, clutter)
    _floor_clutter(params, rng, painter, (x0, x1, y0, y1), (dx0, dx1, dy0, dy1), zf, meshes, clutter)
    record = {
        "room": {"wall_distance_m": {"-x": float(walls[0]), "+x": float(walls[1]), "-y": float(walls[2]),
                                     "+y": float(walls[3])},
                 "table_height_m": table_h, "wall_height_m": wall_h, "ceiling": bool(params.ceiling)},
        "desk": {"x_m": [float(dx0), float(dx1)], "y_m": [float(dy0), float(dy1)], "top_z_m": top_z,
                 **({"face_z_m": face_z} if face_z != top_z else {})},
        "clutter": clutter,
        "surfaces": painter.surfaces,
        "triangles": int(sum(len(b.mesh.faces) for b in meshes)),
    }
    return Background(tuple(meshes), record, replaces_workspace=workspace.kind == "table")


def _room(params: BackgroundParams, rng: np.random.Generator, painter: _Painter, need: float, reach_z: float
          ) -> tuple[list[BackgroundMesh], np.ndarray, float, float]:
    """Floor, walls (each at least ``need`` m from the centre) and ceiling, painted; returns the meshes, the four
    wall distances (-x, +x, -y, +y), the table height and the wall height, metres."""
    walls = rng.uniform(*params.wall_distance_m, size=4)  # -x, +x, -y, +y
    walls = np.maximum(walls, need)
    table_h = float(rng.uniform(*params.table_height_m))
    wall_h = max(float(rng.uniform(*params.wall_height_m)), table_h + reach_z + CAMERA_CLEARANCE_M)
    x0, x1, y0, y1 = -walls[0], walls[1], -walls[2], walls[3]
    zf, zc = -table_h, -table_h + wall_h
    g = params.grid_m
    floor = [grid_quad((x0, y0, zf), (x1 - x0, 0, 0), (0, y1 - y0, 0), s) for s in (g, UNCUT)]
    walls_at = [((x0, y0, zf), (0, y1 - y0, 0), (0, 0, wall_h)),  # -x wall, faces +x
                ((x1, y0, zf), (0, 0, wall_h), (0, y1 - y0, 0)),  # +x wall, faces -x
                ((x0, y0, zf), (0, 0, wall_h), (x1 - x0, 0, 0)),  # -y wall, faces +y
                ((x0, y1, zf), (x1 - x0, 0, 0), (0, 0, wall_h))]  # +y wall, faces -y
    wall_meshes = [merge_grids([grid_arrays(*w, s) for w in walls_at]) for s in (g, UNCUT)]
    meshes = [painter.paint("floor", floor[0], (0.3, 1.5), shadow=floor[1]),
              painter.paint("walls", wall_meshes[0], (0.5, 2.5), shadow=wall_meshes[1])]
    if params.ceiling:
        ceiling = [grid_quad((x0, y0, zc), (0, y1 - y0, 0), (x1 - x0, 0, 0), s) for s in (max(g, 0.25), UNCUT)]
        meshes.append(painter.paint("ceiling", ceiling[0], (1.0, 3.0), shadow=ceiling[1]))
    return meshes, walls, table_h, wall_h


def _clutter_ring(params: BackgroundParams, desk: tuple, ws: tuple[float, float]) -> tuple:
    """The part of the desk (x0, x1, y0, y1) where standing clutter may go: all of it, or (``clutter_reach_m``)
    what lies within that distance of the workspace's edge."""
    if params.clutter_reach_m <= 0:
        return desk
    r = float(params.clutter_reach_m)
    return (max(desk[0], -ws[0] - r), min(desk[1], ws[0] + r), max(desk[2], -ws[1] - r), min(desk[3], ws[1] + r))


def _desk_spot(rng: np.random.Generator, desk: tuple, ws: tuple[float, float], r: float, placed: list):
    """A free (x, y) on the desk ring for an item of radius ``r`` (30 draws at most), or None."""
    dx0, dx1, dy0, dy1 = desk
    hx, hy = ws
    for _ in range(30):
        p = rng.uniform((dx0 + r, dy0 + r), (dx1 - r, dy1 - r)) if dx1 - dx0 > 2 * r and dy1 - dy0 > 2 * r \
            else None
        if p is None:
            return None
        inside_ws = abs(p[0]) < hx + r and abs(p[1]) < hy + r
        if not inside_ws and all(norm(p - q) > r + rq for q, rq in placed):
            return p
    return None


def _desk_clutter(params: BackgroundParams, rng: np.random.Generator, painter: _Painter, pool: list,
                  texture_source: TextureSource | None, target_colors: np.ndarray | None, desk: tuple,
                  ws: tuple[float, float], top_z: float, meshes: list, clutter: list) -> None:
    """Draw the desk clutter (shapes, or meshes of ``pool``), appending to ``meshes`` and the ``clutter`` record."""
    placed = []
    n_desk = int(rng.integers(params.desk_clutter // 2, params.desk_clutter + 1)) if params.desk_clutter else 0
    for k in range(n_desk):
        size = float(rng.uniform(*params.clutter_size_m))
        use_mesh = bool(pool) and rng.random() < params.distractor_prob
        if use_mesh:
            model = pool[int(rng.integers(len(pool)))]
            shape = model.mesh.copy(include_cache=True)  # keeps the model's normals (read or stable ones)
            shape.apply_translation((-shape.centroid[0], -shape.centroid[1], -shape.bounds[0, 2]))
            kind, name, uncut = "mesh", model.name, None
        else:
            kind = CLUTTER_SHAPES[int(rng.integers(len(CLUTTER_SHAPES)))]
            (shape, uncut), name = _shape(kind, size, rng), kind
        r = float(np.linalg.norm(shape.vertices[:, :2], axis=1).max())
        yaw = float(rng.uniform(0, 2 * np.pi))
        p = _desk_spot(rng, desk, ws, r, placed)
        if p is None:
            continue
        placed.append((p, r))
        item = yaw_mesh(shape, yaw, p)
        item.apply_translation((0, 0, top_z))
        shadow = None if uncut is None else yaw_surface(uncut, yaw, (p[0], p[1], top_z))
        bm = _clutter_look(rng, painter, f"clutter{k}", item, kind, texture_source, target_colors, shadow)
        clutter.append({"on": "desk", "kind": kind, "name": name, "position_m": [float(p[0]), float(p[1]), top_z],
                        "yaw_deg": math.degrees(yaw), "radius_m": r, "surface": bm.name})
        meshes.append(bm)


def _clutter_look(rng: np.random.Generator, painter: _Painter, name: str, item: trimesh.Trimesh, kind: str,
                  texture_source: TextureSource | None, target_colors: np.ndarray | None,
                  shadow: trimesh.Trimesh | None = None) -> BackgroundMesh:
    """A desk clutter item's look: a target's colour (``textures.target_color_clutter``), a texture, or (a mesh
    item) its model's own colours with a drawn material; ``shadow``: its :attr:`BackgroundMesh.shadow`."""
    tex_params = painter.tex_params
    plain = tex_params.target_colored(rng, target_colors, len(item.vertices))
    if plain is not None:  # a hard negative in a target's colour
        item.visual = trimesh.visual.ColorVisuals(item, vertex_colors=plain)
        metallic = float(rng.uniform(*tex_params.metallic))
        roughness = float(rng.uniform(*tex_params.roughness))
        painter.surfaces[name] = {"kind": "target_color", "color": [int(x) for x in plain[0, :3]],
                                  "metallic": metallic, "roughness": roughness}
        return BackgroundMesh(name, item, metallic, roughness, shadow)
    if kind != "mesh" or (texture_source is not None and rng.random() < 0.5):
        return painter.paint(name, item, (0.05, 0.4), shadow=shadow)
    # keep the model's own colours; draw the material alone
    metallic = float(rng.uniform(*tex_params.metallic))
    roughness = float(rng.uniform(*tex_params.roughness))
    painter.surfaces[name] = {"kind": "model", "metallic": metallic, "roughness": roughness}
    return BackgroundMesh(name, item, metallic, roughness, shadow)


def _floor_clutter(params: BackgroundParams, rng: np.random.Generator, painter: _Painter, room: tuple, desk: tuple,
                   zf: float, meshes: list, clutter: list) -> None:
    """Draw the boxes on the floor (outside the desk), appending to ``meshes`` and the ``clutter`` record."""
    x0, x1, y0, y1 = room
    dx0, dx1, dy0, dy1 = desk
    n_floor = int(rng.integers(params.floor_clutter // 2, params.floor_clutter + 1)) if params.floor_clutter else 0
    fplaced = []
    for k in range(n_floor):
        ext = np.array([rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.6), rng.uniform(0.3, 1.2)])
        r = norm(ext[:2]) / 2
        yaw = float(rng.uniform(0, 2 * np.pi))
        p = None
        for _ in range(30):
            q = rng.uniform((x0 + r, y0 + r), (x1 - r, y1 - r))
            clear_desk = q[0] < dx0 - r or q[0] > dx1 + r or q[1] < dy0 - r or q[1] > dy1 + r
            if clear_desk and all(norm(q - o) > r + ro for o, ro in fplaced):
                p = q
                break
        if p is None:
            continue
        fplaced.append((p, r))
        lo, hi = -ext / 2 * np.array([1, 1, 0]), ext * np.array([0.5, 0.5, 1])
        item = yaw_mesh(grid_box(lo, hi, 0.05), yaw, p)
        item.apply_translation((0, 0, zf))
        shadow = yaw_surface(grid_box(lo, hi, UNCUT), yaw, (p[0], p[1], zf))
        bm = painter.paint(f"floor_clutter{k}", item, (0.2, 1.0), shadow=shadow)
        clutter.append({"on": "floor", "kind": "box", "name": "box", "position_m": [float(p[0]), float(p[1]), zf],
                        "yaw_deg": math.degrees(yaw), "size_m": [float(x) for x in ext], "surface": bm.name})
        meshes.append(bm)


def merge_by_material(meshes: tuple[BackgroundMesh, ...]) -> list[BackgroundMesh]:
    """Concatenate meshes that share their material factors (fewer draw calls)."""
    groups: dict[tuple[float, float], list[BackgroundMesh]] = {}
    for b in meshes:
        groups.setdefault((b.metallic, b.roughness), []).append(b)
    out = []
    for (metallic, roughness), bs in groups.items():
        if len(bs) == 1:
            out.append(bs[0])
            continue
        mesh = trimesh.util.concatenate([b.mesh for b in bs])
        shadow = None
        if any(b.shadow is not None for b in bs):
            shadow = trimesh.util.concatenate([b.mesh if b.shadow is None else b.shadow for b in bs])
        out.append(BackgroundMesh("+".join(b.name for b in bs), mesh, metallic, roughness, shadow))
    return out


def build_table(
    workspace, rng: np.random.Generator, textures: TextureParams, texture_source: TextureSource | None = None
) -> Background:
    """A textured table top for a config with ``textures`` but no ``background`` (kind 'table' only).

    The slab has the workspace's extent and the workspace mesh's geometry (2 cm thick, top at z = 0), so
    only its colours differ from the untextured table. A bin keeps its plain colour (empty result).
    """
    if workspace.kind != "table":
        return Background((), {"table": None}, replaces_workspace=False)
    source = texture_source if texture_source is not None else TextureSource(textures)
    painter = _Painter(rng, source, textures, 1.0)
    hx, hy = (float(x) for x in workspace.half_extent)
    slab = grid_box((-hx, -hy, -0.02), (hx, hy, 0.0), 0.012)
    mesh = painter.paint("table", slab, (0.2, 1.0), shadow=grid_box((-hx, -hy, -0.02), (hx, hy, 0.0), UNCUT))
    return Background((mesh,), {"surfaces": painter.surfaces}, replaces_workspace=True)


# ------------------------------------------------------------------ desk clutter in physics

CLUTTER_LIFT_M = 0.003  # desk clutter is released this far above where it stood


@dataclass(frozen=True)
class ClutterBody:
    """One desk clutter item as a rigid body.

    Attributes:
        mesh_index: its index in ``Background.meshes``.
        hull: (M, 3) float64 convex hull vertices, metres, in the item's frame (the world frame shifted to its
            base point).
        release_t: (3,) float64 release translation, metres, world frame (the base point lifted by
            :data:`CLUTTER_LIFT_M`; the release rotation is the identity).
    """

    mesh_index: int
    hull: np.ndarray
    release_t: np.ndarray


def clutter_bodies(background: Background) -> list[ClutterBody]:
    """The desk clutter of ``background`` as rigid bodies for :func:`synth.physics.simulate_drop`, in record order.

    The identity rotation with each body's ``release_t`` releases it upright where :func:`build_background`
    stood it.
    """
    from scipy.spatial import ConvexHull

    names = {b.name: i for i, b in enumerate(background.meshes)}
    out = []
    for c in background.record["clutter"]:
        if c["on"] != "desk":
            continue
        i = names[c["surface"]]
        base = np.asarray(c["position_m"], dtype=np.float64)
        v = np.asarray(background.meshes[i].mesh.vertices, dtype=np.float64) - base
        hull = v[np.sort(ConvexHull(v).vertices)]
        out.append(ClutterBody(i, hull, base + np.array([0.0, 0.0, CLUTTER_LIFT_M])))
    return out


def desk_supports(background: Background, workspace) -> list[tuple[np.ndarray, np.ndarray]]:
    """Static boxes ``(centre (3,), half size (3,))`` (metres, world frame) of the desk ring around the workspace.

    Physics already has the workspace (table top or bin floor); these four boxes cover the rest of the desk top
    (``top_z_m`` of the record) so that clutter standing there, and anything that rolls onto it, is held up.
    """
    d = background.record["desk"]
    (x0, x1), (y0, y1), top = d["x_m"], d["y_m"], float(d["top_z_m"])
    hx, hy = (float(x) for x in workspace.half_extent)
    half_t = 0.025
    boxes = []
    for bx0, bx1, by0, by1 in ((x0, -hx, y0, y1), (hx, x1, y0, y1), (-hx, hx, y0, -hy), (-hx, hx, hy, y1)):
        if bx1 - bx0 > 1e-6 and by1 - by0 > 1e-6:
            boxes.append((np.array([(bx0 + bx1) / 2, (by0 + by1) / 2, top - half_t]),
                          np.array([(bx1 - bx0) / 2, (by1 - by0) / 2, half_t])))
    return boxes


def settle_clutter(background: Background, bodies: list[ClutterBody], R: np.ndarray, t: np.ndarray, kept: np.ndarray,
                   reasons: dict[int, str]) -> Background:
    """``background`` with its desk clutter moved to the poses physics gave it (and what fell off removed).

    ``bodies`` is :func:`clutter_bodies`' list; ``R`` (K, 3, 3), ``t`` (K, 3) metres, world frame, and ``kept``
    (K,) bool are the drop's results for those bodies, ``reasons`` the removal reason of each removed body
    index. The baked colours travel with the vertices; normals are rotated. The record's clutter entries gain
    ``"physics": {"kept", "R", "t_m"[, "removed"]}``.
    """
    meshes = list(background.meshes)
    drop: set[int] = set()
    physics_of: dict[str, dict] = {}
    for k, body in enumerate(bodies):
        i = body.mesh_index
        b = meshes[i]
        name = b.name
        if not kept[k]:
            drop.add(i)
            physics_of[name] = {"kept": False, "removed": reasons.get(k, "")}
            continue
        base = np.asarray(next(c for c in background.record["clutter"] if c["surface"] == name)["position_m"])
        v = matmul(np.asarray(b.mesh.vertices, dtype=np.float64) - base, R[k].T) + t[k]
        n = matmul(np.asarray(b.mesh.vertex_normals, dtype=np.float64), R[k].T)
        mesh = trimesh.Trimesh(v, np.asarray(b.mesh.faces), vertex_normals=n, process=False)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.asarray(b.mesh.visual.vertex_colors))
        shadow = None
        if b.shadow is not None:
            sv = matmul(np.asarray(b.shadow.vertices, dtype=np.float64) - base, R[k].T) + t[k]
            shadow = trimesh.Trimesh(sv, np.asarray(b.shadow.faces), process=False)
        meshes[i] = BackgroundMesh(name, mesh, b.metallic, b.roughness, shadow)
        physics_of[name] = {"kept": True, "R": [float(x) for x in R[k].reshape(-1)],
                            "t_m": [float(x) for x in t[k]]}
    record = dict(background.record)
    record["clutter"] = [{**c, "physics": physics_of[c["surface"]]} if c["surface"] in physics_of else c
                         for c in background.record["clutter"]]
    kept_meshes = tuple(b for i, b in enumerate(meshes) if i not in drop)
    record["triangles"] = int(sum(len(b.mesh.faces) for b in kept_meshes))
    return Background(kept_meshes, record, background.replaces_workspace)
