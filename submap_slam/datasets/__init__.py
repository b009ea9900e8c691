"""Datasets: the simulator and one loader per format, behind one ``KIND:ARG`` spec.

``load_dataset("sim:toolbox", seed=0)`` simulates the built-in toolbox world;
``sim:procedural`` a large road-lattice world; ``sim:corridor`` a loop road lined with
landmarks, and its association stressors ``sim:dense`` (landmarks spaced like the sensor noise)
and ``sim:aliased`` (a layout repeated along the corridor); ``toolbox:PATH.mat`` simulates the toolbox
scenario on a classic toolbox world file; ``isam:PATH`` reads an iSAM text log (Victoria
Park); ``mrclam:DIR#N`` reads robot N of a UTIAS MRCLAM dataset; ``g2o:PATH`` / ``toro:PATH``
read a pose+landmark graph whose poses form an odometry chain (DLR); ``islsjf:DIR`` reads an
I-SLSJF simulated world (MATLAB files, e.g. ``islsjf:islsjf/535_data_5_local_maps``);
``vp:DIR`` (``vp`` alone: the shared ``victoria_park/``) reads the raw Victoria Park logs with their GPS;
``carpark:DIR`` (``carpark`` alone: the shared ``carpark/``) turns the ACFR car park's raw laser scans into detections.
``options`` are the fields of the matching configuration (validated; errors name the field).
A relative path is taken as given when it exists, else looked up under the datasets folder
(``$SUBMAP_SLAM_DATA``, else ``../shared/datasets``; :mod:`~submap_slam.datasets.paths`).
"""

from __future__ import annotations

from typing import Any, Callable

from pydantic import BaseModel

from ..stream import Dataset
from .carpark import carpark_kind
from .graph_files import g2o_kind, toro_kind
from .isam_text import isam_kind
from .islsjf import islsjf_kind
from .mrclam import mrclam_kind
from .paths import data_dir, find_data, resolve_data_path
from .simulator import (
    AliasedWorldConfig,
    CorridorWorldConfig,
    DenseWorldConfig,
    ProceduralWorldConfig,
    SensorConfig,
    ToolboxWorldConfig,
    simulate,
)
from .toolbox import default_world, load_toolbox_world
from .victoria_park import vp_kind

__all__ = [
    "DATASET_KINDS",
    "DatasetKind",
    "dataset_config",
    "build_dataset",
    "load_dataset",
    "data_dir",
    "find_data",
    "simulate",
    "ToolboxWorldConfig",
    "ProceduralWorldConfig",
    "SensorConfig",
    "default_world",
    "load_toolbox_world",
]


_WORLDS = {"toolbox": ToolboxWorldConfig, "procedural": ProceduralWorldConfig, "corridor": CorridorWorldConfig,
           "dense": DenseWorldConfig, "aliased": AliasedWorldConfig}
_SIMULATED = (ToolboxWorldConfig, ProceduralWorldConfig, CorridorWorldConfig)  # what simulate() takes

DatasetKind = Callable[[str, dict[str, Any]], BaseModel]
"""``(ARG of the spec, options) → validated configuration``: the one signature of every kind."""


def _sim_config(arg: str, options: dict[str, Any]) -> BaseModel:
    """sim:WORLD — a simulated world: toolbox, procedural, corridor, dense or aliased.

    ``options`` are the fields of the world's configuration (:mod:`~submap_slam.datasets.simulator`).
    """
    if arg not in _WORLDS:
        raise ValueError(f"unknown simulated world {arg!r}; choose one of: {', '.join(_WORLDS)}")
    return _WORLDS[arg].model_validate(options)


def _toolbox_file_config(arg: str, options: dict[str, Any]) -> BaseModel:
    """toolbox:PATH — the toolbox scenario simulated on an EKF-SLAM toolbox world (bailey/example_webmap.mat).

    ``PATH`` is taken as given, else under the datasets folder (:mod:`~submap_slam.datasets.paths`);
    ``options`` are the other fields of :class:`~submap_slam.datasets.simulator.ToolboxWorldConfig`.
    """
    if not arg:
        raise ValueError("toolbox: needs the path of a .mat world, e.g. toolbox:bailey/example_webmap.mat")
    return ToolboxWorldConfig.model_validate({**options, "world_file": resolve_data_path(arg, "toolbox world file")})


DATASET_KINDS: dict[str, DatasetKind] = {
    "sim": _sim_config,
    "toolbox": _toolbox_file_config,
    "isam": isam_kind,
    "mrclam": mrclam_kind,
    "islsjf": islsjf_kind,
    "g2o": g2o_kind,
    "toro": toro_kind,
    "vp": vp_kind,
    "carpark": carpark_kind,
}
"""Dataset kind → function ``(arg, options) → validated configuration`` (:data:`DatasetKind`),
whose docstring's first line is its usage. A file format's configuration has a
``load() → Dataset`` method; a simulated world's is passed to :func:`simulate`
(:func:`build_dataset` does either)."""


def _split(spec: str) -> tuple[str, str]:
    kind, _, arg = spec.partition(":")
    if kind not in DATASET_KINDS:
        raise ValueError(f"unknown dataset kind {kind!r} in {spec!r}; use KIND:ARG with KIND one of: {', '.join(DATASET_KINDS)}")
    return kind, arg


def dataset_config(spec: str, options: dict[str, Any] | None = None) -> BaseModel:
    """The validated configuration of dataset ``spec`` (``KIND:ARG``) with ``options``."""
    kind, arg = _split(spec)
    return DATASET_KINDS[kind](arg, dict(options or {}))


def build_dataset(config: BaseModel, seed: int = 0) -> Dataset:
    """The dataset a configuration of :data:`DATASET_KINDS` describes: a simulated world's is
    simulated with ``seed``; a file format's is read by its ``load()`` (``seed`` is unused)."""
    if isinstance(config, _SIMULATED):
        return simulate(config, seed)
    load = getattr(config, "load", None)
    if not callable(load):
        raise TypeError(f"{type(config).__name__} is neither a simulated world nor a file configuration with load()")
    return load()


def load_dataset(spec: str, seed: int = 0, options: dict[str, Any] | None = None) -> Dataset:
    """Build the dataset named by ``spec`` (``KIND:ARG``); simulated ones use ``seed``."""
    return build_dataset(dataset_config(spec, options), seed)
