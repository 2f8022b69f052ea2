"""Worlds for the synthetic camera: a georeferenced aerial raster with an exact label mask,
optional elevation and dynamic objects — the model (:mod:`sitl.world.model`: classes, the
georeferencing convention, :class:`World`), the procedural generator
(:mod:`sitl.world.generate`) and file I/O (:mod:`sitl.world.io`). Everything is importable
from here as before (``from sitl.world import World, generate_world``)."""

from sitl.world.generate import WorldGenParams, generate_world
from sitl.world.io import (
    SIDECAR_NAME,
    load_dem,
    load_geotiff,
    load_labelled_tile,
    load_world,
    open_world,
    save_dem,
    save_world,
)
from sitl.world.model import (
    BARE_SOIL,
    BUILDING,
    COARSE_CLASSES,
    GRASS,
    OTHER,
    PERSON,
    ROAD,
    SAFE_CLASSES,
    TREES,
    UNLABELED,
    VEGETATION,
    VEHICLE,
    WATER,
    Feature,
    FootprintLabels,
    MovingObject,
    ObjectPose,
    World,
    is_safe_class,
)

__all__ = [
    "BARE_SOIL", "BUILDING", "COARSE_CLASSES", "GRASS", "OTHER", "PERSON", "ROAD",
    "SAFE_CLASSES", "SIDECAR_NAME", "TREES", "UNLABELED", "VEGETATION", "VEHICLE", "WATER",
    "Feature", "FootprintLabels", "MovingObject", "ObjectPose", "World", "WorldGenParams",
    "generate_world", "is_safe_class", "load_dem", "load_geotiff", "load_labelled_tile",
    "load_world", "open_world", "save_dem", "save_world",
]
