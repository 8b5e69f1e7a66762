"""Object library: user meshes, BOP model folders, a built-in procedural set and REAL275 category
families, all as :class:`ObjectModel` (metres, object frame, vertex colours), plus BOP ``models/``
writing and collision geometry for MuJoCo.
"""

from synth.assets.categories import CATEGORIES, category_instance
from synth.assets.collision import check_solid, collision_parts
from synth.assets.io import (
    check_replaceable,
    load_bop_models,
    load_mesh,
    models_info_entry,
    write_bop_eval_models,
    write_bop_models,
)
from synth.assets.library import SOURCES, load_library
from synth.assets.model import ObjectModel, mesh_diameter
from synth.assets.procedural import builtin_instances

__all__ = [
    "CATEGORIES",
    "SOURCES",
    "ObjectModel",
    "builtin_instances",
    "category_instance",
    "check_replaceable",
    "check_solid",
    "collision_parts",
    "load_bop_models",
    "load_library",
    "load_mesh",
    "mesh_diameter",
    "models_info_entry",
    "write_bop_eval_models",
    "write_bop_models",
]
