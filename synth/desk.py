"""What lies flat on a room's desk: papers, boards and printed patterns, and a marker board under the workspace.

Real LM-O frames show a desk seen from above: a marker board (white, with a ring of black square markers) under
the objects, papers, posters and boards around and under it. :func:`draw_flat_items` and
:func:`draw_marker_board` build that for :func:`synth.background.build_background` (``background.flat_items``,
``background.marker_board_m``; both off by default, so existing configs keep their bytes).

Flat items are thin quads stacked in :data:`FLAT_STEP_M` layers *below* the table plane z = 0 on which the targets
stand (the desk face is lowered by the stack, :func:`stack_depth`): the last layer lies at z = 0, so nothing flat
rises into a target (a target dips into the top layer at most as into the table, by the physics tolerance) and
overlapping sheets never share a depth (a 32-bit float depth buffer with a 1 cm near plane resolves 0.03 mm at
2 m). They are un-annotated geometry like the rest of the room: label 0, occluders in ``visib_fract``, never in
physics. World frame of :mod:`synth.sampling`: z up, workspace centred on the origin, metres.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from synth import room_geometry
from synth.room_geometry import BackgroundMesh, box_arrays, grid_arrays, grid_box, grid_quad, merge_grids, yaw_mesh


def quad_arrays(x0: float, y0: float, size: float, z: float, spacing: float):
    """Grid arrays of the upward-facing square [x0, x0 + size] x [y0, y0 + size] at height ``z``, metres."""
    return grid_arrays((x0, y0, z), (size, 0.0, 0.0), (0.0, size, 0.0), spacing)


def yawed(mesh: trimesh.Trimesh, yaw: float, xyz) -> trimesh.Trimesh:
    """``mesh`` turned by ``yaw`` radians about world z and moved by ``xyz`` (metres); its normals turned with it
    (:func:`synth.room_geometry.yaw_mesh` with a height)."""
    out = yaw_mesh(mesh, yaw, xyz[:2])
    normals = np.asarray(out.vertex_normals)
    out.vertices = np.asarray(out.vertices) + np.array([0.0, 0.0, float(xyz[2])])
    out.vertex_normals = normals  # setting the vertices clears the cache
    return out


FLAT_STEP_M = 0.00015  # one layer of the flat stack
FLAT_KINDS = ("paper", "board", "print")
MARKERS_PER_SIDE = 7  # LM-O's board: 7 markers along each side (24 in the ring)
MARKER_CELLS = 5  # each marker: a 5 x 5 cell square, black border cells, 3 x 3 random inner cells
BOARD_LAYERS = 3  # white board, black markers, white marker cells
OUTER_GRID_FACTOR = 4  # beyond background.desk_fine_reach_m the desk top's vertices are this much farther apart


def flat_count(n_max: int, rng: np.random.Generator) -> int:
    """How many flat items a scene draws: uniform in [n_max // 2, n_max] (no draw for 0)."""
    return int(rng.integers(n_max // 2, n_max + 1)) if n_max else 0


def stack_depth(n_flat: int, board: bool) -> float:
    """How far below the table plane the desk face lies under ``n_flat`` items (and a marker board), metres."""
    return (n_flat + (BOARD_LAYERS if board else 0)) * FLAT_STEP_M


def _painted_flat(painter, name: str, kind: str, w: float, h: float, rng: np.random.Generator
                  ) -> BackgroundMesh:
    """A ``w`` x ``h`` quad centred on the origin at z = 0, painted: a print takes a texture as drawn, a board a
    texture darkened a little, a paper a texture faded towards off-white."""
    mesh, uncut = (grid_quad((-w / 2, -h / 2, 0.0), (w, 0.0, 0.0), (0.0, h, 0.0), s)
                   for s in (max(min(w, h) / 16, 0.004), room_geometry.UNCUT))
    bm = painter.paint(name, mesh, (0.05, 0.5) if kind == "print" else (0.1, 0.6), shadow=uncut)
    if kind != "print":
        rgb = np.asarray(bm.mesh.visual.vertex_colors[:, :3], dtype=np.float64)
        if kind == "paper":
            white = 255.0 * rng.uniform(0.85, 1.0)
            rgb = white + (rgb - white) * rng.uniform(0.1, 0.4)
        else:
            rgb = rgb * rng.uniform(0.6, 0.95)
        cols = np.concatenate([np.clip(np.rint(rgb), 0, 255), np.full((len(rgb), 1), 255.0)], axis=1)
        bm.mesh.visual = trimesh.visual.ColorVisuals(bm.mesh, vertex_colors=cols.astype(np.uint8))
        painter.surfaces[name]["fade"] = kind
    return bm


def draw_flat_items(params, rng: np.random.Generator, painter, desk: tuple, n: int, slots: int, top_z: float,
                    meshes: list, clutter: list) -> None:
    """Draw ``n`` flat items on the desk, appending their meshes and ``clutter`` records (``"on": "desk_flat"``).

    Args:
        params: the ``background`` section (``flat_size_m``, ``flat_reach_m``).
        rng: the scene's 'background' stream.
        painter: the room's :class:`synth.background._Painter`.
        desk: ``(x0, x1, y0, y1)`` desk top extent, metres; items stay on it.
        n: items to draw (:func:`flat_count`); slots: layers of the whole stack (items and board).
        top_z: the table plane (the stack's top layer), metres.
    """
    dx0, dx1, dy0, dy1 = desk
    reach = float(params.flat_reach_m)
    for k in range(n):
        kind = FLAT_KINDS[int(rng.integers(len(FLAT_KINDS)))]
        w = float(rng.uniform(*params.flat_size_m))
        h = w * (1 / math.sqrt(2) if kind == "paper" else float(rng.uniform(0.5, 1.0)))
        r = 0.5 * math.hypot(w, h)
        lo = (max(dx0 + r, -reach), max(dy0 + r, -reach))
        hi = (min(dx1 - r, reach), min(dy1 - r, reach))
        p = rng.uniform(lo, hi) if lo[0] < hi[0] and lo[1] < hi[1] else np.zeros(2)
        yaw = float(rng.uniform(0, 2 * np.pi))
        name = f"flat{k}"
        bm = _painted_flat(painter, name, kind, w, h, rng)
        z = top_z - (slots - 1 - k) * FLAT_STEP_M
        item = yawed(bm.mesh, yaw, (float(p[0]), float(p[1]), z))
        shadow = room_geometry.yaw_surface(bm.shadow, yaw, (float(p[0]), float(p[1]), z))
        meshes.append(BackgroundMesh(name, item, bm.metallic, bm.roughness, shadow))
        clutter.append({"on": "desk_flat", "kind": "flat", "name": kind,
                        "position_m": [float(p[0]), float(p[1]), float(z)], "yaw_deg": math.degrees(yaw),
                        "size_m": [w, h], "surface": name})


def _marker_cells(rng: np.random.Generator, side: float) -> tuple[list, list]:
    """Black marker squares and white inner cells of a board of ``side`` metres centred on the origin:
    ``(black, white)`` lists of (x0, y0, size) squares, metres, board frame."""
    n = MARKERS_PER_SIDE
    margin = 0.03 * side
    s = (side - 2 * margin) / (n + 0.3 * (n - 1))
    step = 1.3 * s
    black, white = [], []
    c = s / MARKER_CELLS
    for i in range(n):
        for j in range(n):
            if 0 < i < n - 1 and 0 < j < n - 1:
                continue  # the ring only
            x0, y0 = -side / 2 + margin + i * step, -side / 2 + margin + j * step
            black.append((x0, y0, s))
            bits = rng.random((MARKER_CELLS - 2, MARKER_CELLS - 2)) < 0.5
            for a, b in zip(*np.nonzero(bits), strict=True):
                white.append((x0 + (a + 1) * c, y0 + (b + 1) * c, c))
    return black, white


def draw_marker_board(params, rng: np.random.Generator, painter, top_z: float, meshes: list, clutter: list) -> None:
    """Draw LM-O's marker board under the workspace (side ``params.marker_board_m``, centred within 3 cm of the
    origin, any yaw) as the stack's top :data:`BOARD_LAYERS` layers: its white top at ``top_z - 2`` layers, the
    black markers above it, their white cells at ``top_z``."""
    side = float(params.marker_board_m)
    p = rng.uniform(-0.03, 0.03, size=2)
    yaw = float(rng.uniform(0, 2 * np.pi))
    black, white = _marker_cells(rng, side)
    board_grey = float(rng.uniform(200, 245))
    black_grey = float(rng.uniform(10, 40))
    board_at = (-side / 2, -side / 2, side, top_z - 2 * FLAT_STEP_M)
    parts = {
        "marker_board": ([quad_arrays(*board_at, max(side / 30, 0.01))], board_grey),
        "marker_board_black": ([quad_arrays(x, y, s, top_z - FLAT_STEP_M, s) for x, y, s in black], black_grey),
        "marker_board_white": ([quad_arrays(x, y, s, top_z, s) for x, y, s in white] or
                               [quad_arrays(0.0, 0.0, 1e-4, top_z, 1e-4)], board_grey),
    }
    metallic, roughness = 0.0, float(rng.uniform(0.5, 0.9))
    for name, (arrays, grey) in parts.items():
        mesh = merge_grids(arrays)
        cols = np.empty((len(mesh.vertices), 4), np.uint8)
        cols[:, :3] = int(round(grey))
        cols[:, 3] = 255
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=cols)
        item = yawed(mesh, yaw, (float(p[0]), float(p[1]), 0.0))
        shadow = None  # the markers' cells are single quads already
        if name == "marker_board":
            uncut = merge_grids([quad_arrays(*board_at, room_geometry.UNCUT)])
            shadow = room_geometry.yaw_surface(uncut, yaw, (float(p[0]), float(p[1]), 0.0))
        meshes.append(BackgroundMesh(name, item, metallic, roughness, shadow))
        painter.surfaces[name] = {"kind": "marker_board", "grey": grey, "metallic": metallic, "roughness": roughness}
    clutter.append({"on": "desk_flat", "kind": "marker_board", "name": "marker_board",
                    "position_m": [float(p[0]), float(p[1]), float(top_z)], "yaw_deg": math.degrees(yaw),
                    "size_m": [side, side], "markers": len(black), "surface": "marker_board"})


def draw_desk_flats(params, rng: np.random.Generator, painter, desk: tuple, n_flat: int, top_z: float, meshes: list,
                    clutter: list) -> None:
    """The flat stack of a desk: ``n_flat`` items (:func:`draw_flat_items`) under a marker board when
    ``params.marker_board_m`` > 0 (:func:`draw_marker_board`)."""
    slots = n_flat + (BOARD_LAYERS if params.marker_board_m else 0)
    draw_flat_items(params, rng, painter, desk, n_flat, slots, top_z, meshes, clutter)
    if params.marker_board_m:
        draw_marker_board(params, rng, painter, top_z, meshes, clutter)


def _graded(lo: float, hi: float, reach: float, fine: float, coarse: float) -> np.ndarray:
    """Sorted coordinates from ``lo`` to ``hi``: ``fine`` apart within [-reach, reach], ``coarse`` apart beyond."""
    a, b = max(lo, -reach), min(hi, reach)
    pieces = [np.array([lo, hi])]
    if a < b:
        pieces.append(np.linspace(a, b, max(1, math.ceil((b - a) / fine)) + 1))
    for u, v in ((lo, a), (b, hi)):
        if v - u > 1e-9:
            pieces.append(np.linspace(u, v, max(1, math.ceil((v - u) / coarse)) + 1))
    xs = np.unique(np.concatenate(pieces))
    return xs[np.concatenate([[True], np.diff(xs) > 1e-9])]


def graded_desk(lo, hi, fine: float, reach: float) -> trimesh.Trimesh:
    """The desk slab [lo, hi] (metres, no bottom) whose top has vertices ``fine`` apart within ``reach`` of the
    origin along x and y and :data:`OUTER_GRID_FACTOR` times farther apart beyond: one tensor grid, so no
    T-junctions (no cracks between the fine and coarse parts); the sides as :func:`synth.background.grid_box`'s."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    coarse = fine * OUTER_GRID_FACTOR
    xs = _graded(lo[0], hi[0], reach, fine, coarse)
    ys = _graded(lo[1], hi[1], reach, fine, coarse)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    verts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, hi[2])], axis=1)
    idx = np.arange(gx.size).reshape(gx.shape)
    p00, p10, p01, p11 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])
    top = (verts, faces, np.tile([0.0, 0.0, 1.0], (len(verts), 1)))
    sides = box_arrays(lo, hi, coarse, skip_bottom=True)[1:]
    return merge_grids([top, *sides])


def desk_slab(params, rng: np.random.Generator, desk: tuple, top_z: float, thickness: float
              ) -> tuple[trimesh.Trimesh, int, float]:
    """The desk slab over ``desk`` = (x0, x1, y0, y1), metres, and its flat stack's size.

    Returns ``(mesh, n_flat, face_z)``: the slab (:func:`graded_desk` with ``background.desk_fine_reach_m``, else
    :func:`synth.background.grid_box`), how many flat items to draw (:func:`flat_count`; its one draw from ``rng``
    only when ``flat_items`` or ``marker_board_m`` asks for a stack) and the height of the slab's top face, the
    table plane ``top_z`` lowered by the stack (:func:`stack_depth`).
    """
    n_flat, face_z = 0, top_z
    if params.flat_items or params.marker_board_m:
        n_flat = flat_count(params.flat_items, rng)
        face_z = top_z - stack_depth(n_flat, params.marker_board_m > 0)
    x0, x1, y0, y1 = desk
    lo, hi = (x0, y0, face_z - thickness), (x1, y1, face_z)
    if params.desk_fine_reach_m > 0:
        return graded_desk(lo, hi, params.desk_grid_m, params.desk_fine_reach_m), n_flat, face_z
    return grid_box(lo, hi, params.desk_grid_m, skip_bottom=True), n_flat, face_z
