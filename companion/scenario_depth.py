"""The elevation scenarios' part of the suite (issue 15): the scene's world
(:func:`sitl.world.scenes.elevation_scene`, cached per process), the vehicle's DEM of it
(``[terrain] dem_file``: the world's surface written as a GeoTIFF into the run's log
directory, read by the app as any DEM) when the run has depth, the camera rendering the
heights (ray-marched, so roofs, banks and hills are seen from where they really are), and the
scores of the touchdown against the scene (the hazard under the footprint, the slope there).
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

from companion.config import AppConfig
from companion.scenario_specs import ScenarioResult
from sitl.world import save_dem
from sitl.world.scenes import FOOTPAD_SLOPE_DEG, Scene, elevation_scene, slope_deg_at

DEM_CELL_M = 0.5
_SCENES: dict[tuple[str, int, tuple[float, ...]], Scene] = {}


def scene_of(kind: str, seed: int, home: tuple[float, ...]) -> Scene:
    """The scene of ``seed`` centred on ``home`` (built once per process; a fresh copy of its
    world each call: runs add moving objects)."""
    key = (kind, int(seed), tuple(home))
    if key not in _SCENES:
        if len(_SCENES) >= 4:
            _SCENES.pop(next(iter(_SCENES)))
        _SCENES[key] = elevation_scene(kind, int(seed), home[0], home[1], home[2])
    sc = _SCENES[key]
    return dataclasses.replace(sc, world=copy.deepcopy(sc.world))


def with_depth(cfg: AppConfig, world: Any, log_dir: Path) -> AppConfig:
    """``cfg`` with ``[terrain] dem_file`` = the world's surface as a GeoTIFF in ``log_dir``."""
    path = save_dem(world, log_dir / "dem.tif", DEM_CELL_M)
    return dataclasses.replace(cfg, terrain=dataclasses.replace(cfg.terrain,
                                                                 dem_file=str(path)))


def render_heights(camera: Any) -> None:
    """Make a :class:`companion.camera_source.WorldSource` ray-march the world's heights."""
    camera.cam.use_elevation = True


def score_touchdown(res: ScenarioResult, scene: Scene, lat_deg: float, lon_deg: float,
                    length_m: float, width_m: float, t_s: float) -> None:
    """The scene's hazard under the touchdown footprint (``res.touchdown_on``: the scene's
    kind, "" = none) and the true slope there (``res.touchdown_slope_deg``)."""
    w = scene.world
    res.touchdown_slope_deg = round(slope_deg_at(w, lat_deg, lon_deg), 1)
    hz = scene.hazard_class
    if hz is not None:
        fl = w.labels_in_footprint(lat_deg, lon_deg, length_m, width_m, 0.0, t_s)
        res.touchdown_on = scene.kind if fl.counts.get(hz, 0) > 0 else ""
    elif res.touchdown_slope_deg > FOOTPAD_SLOPE_DEG:
        res.touchdown_on = "slope"
