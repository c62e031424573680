"""Parameters of the dispatch model, read from ROS 2 style YAML files.

Every parameter of the model lives in ``config/model.yaml`` (``/**: ros__parameters:``
layout, so the same file is a ``--params-file`` for the nodes). The dataclass
defaults below equal SPEC.md's; a test keeps the shipped YAML and them in step.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
from dataclasses import dataclass, field
from typing import Any, Mapping

import yaml


class ConfigError(ValueError):
    """A configuration file or value is wrong; the message names the file and key."""


@dataclass(frozen=True)
class ModelConfig:
    """The dispatch model's parameters (units in the names)."""

    robot_radius_m: float = 0.5
    v_max_mps: float = 2.0
    a_max_mps2: float = 1.0
    battery_capacity_m: float = 2000.0
    charge_threshold: float = 0.30
    charge_rate_factor: float = 16.0
    reserve_soc: float = 0.05
    la_length: int = 5
    max_unstarted: int = 1
    pickup_s: float = 0.0
    dropoff_s: float = 0.0
    alpha: float = 1.0

    def __post_init__(self) -> None:
        positive = ("robot_radius_m", "v_max_mps", "a_max_mps2", "battery_capacity_m",
                    "charge_rate_factor")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"model parameter {name}={value!r} must be a positive finite number")
        for name in ("charge_threshold", "reserve_soc"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ConfigError(f"model parameter {name}={value!r} must be in [0, 1]")
        for name in ("pickup_s", "dropoff_s", "alpha"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"model parameter {name}={value!r} must be a finite number >= 0")
        for name in ("la_length", "max_unstarted"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ConfigError(f"model parameter {name}={value!r} must be an integer >= 1")

    def replace(self, **changes: Any) -> "ModelConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def config_dir() -> str:
    """The directory holding the shipped YAML files.

    Installed: ``<prefix>/share/mrta_ros/config`` (found through ament_index when
    AMENT_PREFIX_PATH is set, else under ``sys.prefix``). From a source checkout:
    the repository's ``config/``.
    """
    candidates = []
    try:  # pure Python, no rclpy needed
        from ament_index_python.packages import get_package_share_directory

        candidates.append(os.path.join(get_package_share_directory("mrta_ros"), "config"))
    except Exception:  # noqa: BLE001 - not found / not installed: try the next place
        pass
    candidates.append(os.path.join(sys.prefix, "share", "mrta_ros", "config"))
    candidates.append(os.path.join(os.path.dirname(__file__), "..", "..", "config"))
    for path in candidates:
        if os.path.isfile(os.path.join(path, "model.yaml")):
            return os.path.abspath(path)
    raise ConfigError("cannot find the mrta_ros config directory (looked in: "
                      + ", ".join(os.path.abspath(c) for c in candidates) + ")")


def read_ros_parameters(path: str, node: str | None = None) -> dict:
    """Read a ROS 2 params file and return the ``ros__parameters`` mapping.

    Parameters for ``/**`` are merged with those of ``node`` (node-specific win),
    as ROS 2 does.
    """
    try:
        with open(path, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping of node names to ros__parameters")
    params: dict = {}
    keys = ["/**"] + ([node, "/" + node] if node else [])
    for key in keys:
        section = doc.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ConfigError(f"{path}: section {key!r} must hold a 'ros__parameters' mapping")
        params.update(section["ros__parameters"])
    if not params and doc:
        raise ConfigError(f"{path}: no ros__parameters under '/**'" + (f" or {node!r}" if node else ""))
    return params


def dataclass_from_params(cls, params: Mapping[str, Any], *, source: str):
    """Build dataclass ``cls`` from a parameter mapping; unknown keys are errors."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise ConfigError(f"{source}: unknown parameter(s) {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(names))})")
    values = {}
    for key, value in params.items():
        default = names[key].default
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        values[key] = value
    try:
        return cls(**values)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_model_config(path: str | None = None, **overrides: Any) -> ModelConfig:
    """The model configuration: ``path`` (default: the shipped model.yaml) plus overrides."""
    path = path or os.path.join(config_dir(), "model.yaml")
    params = read_ros_parameters(path)
    params.update(overrides)
    return dataclass_from_params(ModelConfig, params, source=path)


@dataclass(frozen=True)
class GeneratorConfig:
    """Defaults of the scenario generator (config/scenario.yaml)."""

    floor_w_m: float = 64.0
    floor_h_m: float = 64.0
    n_robots: int = 10
    n_tasks: int = 505
    dist: str = "gaussian"
    gaussian_mean_s: float = 600.0
    gaussian_std_s: float = 50.0
    uniform_low_s: float = 0.0
    uniform_high_s: float = 1000.0
    initial_soc: float = 1.0
    min_robot_separation_m: float = 1.5
    dock_x_m: tuple = field(default=(8.0, 24.0, 40.0, 56.0))
    dock_y_m: tuple = field(default=(0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.dist not in ("gaussian", "uniform"):
            raise ConfigError(f"generator parameter dist={self.dist!r} must be 'gaussian' or 'uniform'")
        if len(self.dock_x_m) != len(self.dock_y_m):
            raise ConfigError("generator parameters dock_x_m and dock_y_m must have the same length")
        object.__setattr__(self, "dock_x_m", tuple(float(v) for v in self.dock_x_m))
        object.__setattr__(self, "dock_y_m", tuple(float(v) for v in self.dock_y_m))


def load_generator_config(path: str | None = None, **overrides: Any) -> GeneratorConfig:
    path = path or os.path.join(config_dir(), "scenario.yaml")
    params = read_ros_parameters(path)
    params.update(overrides)
    return dataclass_from_params(GeneratorConfig, params, source=path)
