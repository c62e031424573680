"""Scenario files: the unit of reproducibility (SPEC.md "Scenario file").

One JSON document holds everything an episode needs::

    {"floor": [64, 64],
     "robots": [{"id": "r0", "x": 12.5, "y": 40.1, "soc": 1.0}, ...],
     "docks":  [{"id": "d0", "x": 8, "y": 0}, ...],
     "tasks":  [{"id": "t0", "arrival": 512.31,
                 "origin": [3.2, 60.0], "destination": [50.1, 7.7]}, ...]}

Robots may also carry per-robot limits ``v_max``, ``a_max`` [m/s, m/s^2] and
``radius`` [m]; missing ones take the model defaults. Tasks must be sorted by
arrival (ties keep file order). ``load_scenario`` validates everything and
raises :class:`ScenarioError` naming the field and the offending entry.
"""
from __future__ import annotations

import importlib.resources
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import GeneratorConfig

MAX_ID_LEN = 64
DEFAULT_RADIUS_M = 0.5  # SPEC default robot radius, for the overlap check


class ScenarioError(ValueError):
    """A scenario document is malformed; the message says where and what."""


@dataclass
class Scenario:
    """A validated scenario, as arrays (robots and tasks in file order)."""

    floor: tuple  # (W, H) [m]
    robot_ids: list
    robot_xy: np.ndarray  # (N, 2) [m]
    robot_soc: np.ndarray  # (N,)
    robot_v_max: np.ndarray  # (N,) [m/s]; NaN = model default
    robot_a_max: np.ndarray  # (N,) [m/s^2]; NaN = model default
    robot_radius: np.ndarray  # (N,) [m]; NaN = model default
    dock_ids: list
    dock_xy: np.ndarray  # (K, 2) [m]
    task_ids: list
    task_arrival: np.ndarray  # (M,) [s], sorted
    task_origin: np.ndarray  # (M, 2) [m]
    task_dest: np.ndarray  # (M, 2) [m]
    name: str = ""

    @property
    def n_robots(self) -> int:
        return len(self.robot_ids)

    @property
    def n_tasks(self) -> int:
        return len(self.task_ids)

    def to_dict(self) -> dict:
        robots = []
        for i, rid in enumerate(self.robot_ids):
            entry = {"id": rid, "x": float(self.robot_xy[i, 0]), "y": float(self.robot_xy[i, 1]),
                     "soc": float(self.robot_soc[i])}
            for key, arr in (("v_max", self.robot_v_max), ("a_max", self.robot_a_max),
                             ("radius", self.robot_radius)):
                if not math.isnan(arr[i]):
                    entry[key] = float(arr[i])
            robots.append(entry)
        return {
            "floor": [float(self.floor[0]), float(self.floor[1])],
            "robots": robots,
            "docks": [{"id": did, "x": float(x), "y": float(y)}
                      for did, (x, y) in zip(self.dock_ids, self.dock_xy, strict=True)],
            "tasks": [{"id": tid, "arrival": float(a), "origin": [float(o[0]), float(o[1])],
                       "destination": [float(d[0]), float(d[1])]}
                      for tid, a, o, d in zip(self.task_ids, self.task_arrival,
                                              self.task_origin, self.task_dest, strict=True)],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    def save(self, path: str) -> None:
        with open(path, "w", encoding="utf-8") as f:
            f.write(self.to_json())
            f.write("\n")


def _reject_constant(name: str):
    raise ScenarioError(f"{name} is not a number JSON allows (NaN/Infinity are refused)")


def parse_scenario(text: str, *, source: str = "scenario") -> Scenario:
    """Parse and validate a scenario JSON document."""
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{source}: not valid JSON: {exc.msg} at line {exc.lineno} "
                            f"column {exc.colno}") from None
    return scenario_from_dict(doc, source=source)


def load_scenario(path: str) -> Scenario:
    """Read, parse and validate a scenario file."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a UTF-8 text file") from None
    scenario = parse_scenario(text, source=path)
    scenario.name = path
    return scenario


class _Checker:
    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, what: str):
        raise ScenarioError(f"{self.source}: {where}: {what}")

    def number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            self.fail(where, f"must be finite, got {value!r}")
        return float(value)

    def ident(self, value: Any, where: str, seen: dict) -> str:
        if not isinstance(value, str):
            self.fail(where, f"expected a string id, got {type(value).__name__} {value!r}")
        if not value or len(value) > MAX_ID_LEN:
            self.fail(where, f"id must be 1..{MAX_ID_LEN} characters, got {value!r}")
        if value in seen:
            self.fail(where, f"duplicate id {value!r} (first used at {seen[value]})")
        seen[value] = where
        return value

    def point(self, value: Any, where: str, floor: tuple) -> tuple:
        if not isinstance(value, list) or len(value) != 2:
            self.fail(where, f"expected [x, y], got {value!r}")
        x = self.number(value[0], where + "[0]")
        y = self.number(value[1], where + "[1]")
        self.on_floor(x, y, where, floor)
        return x, y

    def on_floor(self, x: float, y: float, where: str, floor: tuple) -> None:
        if not (0.0 <= x <= floor[0] and 0.0 <= y <= floor[1]):
            self.fail(where, f"({x}, {y}) is off the floor [0, {floor[0]}] x [0, {floor[1]}]")

    def entries(self, doc: dict, key: str, *, allow_empty: bool) -> list:
        if key not in doc:
            self.fail(key, "missing")
        value = doc[key]
        if not isinstance(value, list):
            self.fail(key, f"expected a list, got {type(value).__name__}")
        if not value and not allow_empty:
            self.fail(key, "must not be empty")
        for i, entry in enumerate(value):
            if not isinstance(entry, dict):
                self.fail(f"{key}[{i}]", f"expected an object, got {type(entry).__name__}")
        return value

    def require(self, entry: dict, keys: tuple, where: str, optional: tuple = ()) -> None:
        for k in keys:
            if k not in entry:
                self.fail(where, f"missing key {k!r}")
        extra = set(entry) - set(keys) - set(optional)
        if extra:
            self.fail(where, f"unknown key(s) {sorted(extra)}")


def scenario_from_dict(doc: Any, *, source: str = "scenario") -> Scenario:
    """Validate a decoded scenario document and build a :class:`Scenario`."""
    c = _Checker(source)
    if not isinstance(doc, dict):
        c.fail("document", f"expected a JSON object, got {type(doc).__name__}")
    unknown = set(doc) - {"floor", "robots", "docks", "tasks", "name", "meta"}
    if unknown:
        c.fail("document", f"unknown top-level key(s) {sorted(unknown)}")
    if "floor" not in doc:
        c.fail("floor", "missing")
    floor = doc["floor"]
    if not isinstance(floor, list) or len(floor) != 2:
        c.fail("floor", f"expected [W, H], got {floor!r}")
    floor = (c.number(floor[0], "floor[0]"), c.number(floor[1], "floor[1]"))
    if floor[0] <= 0 or floor[1] <= 0:
        c.fail("floor", f"W and H must be positive, got {list(floor)}")

    ids: dict = {}
    robots = c.entries(doc, "robots", allow_empty=False)
    n = len(robots)
    r_xy = np.zeros((n, 2))
    r_soc = np.zeros(n)
    limits = {k: np.full(n, np.nan) for k in ("v_max", "a_max", "radius")}
    r_ids = []
    for i, r in enumerate(robots):
        where = f"robots[{i}]"
        c.require(r, ("id", "x", "y", "soc"), where, optional=("v_max", "a_max", "radius"))
        r_ids.append(c.ident(r["id"], where + ".id", ids))
        x, y = c.number(r["x"], where + ".x"), c.number(r["y"], where + ".y")
        c.on_floor(x, y, where, floor)
        r_xy[i] = (x, y)
        soc = c.number(r["soc"], where + ".soc")
        if not 0.0 <= soc <= 1.0:
            c.fail(where + ".soc", f"must be in [0, 1], got {soc}")
        r_soc[i] = soc
        for key, arr in limits.items():
            if key in r:
                value = c.number(r[key], f"{where}.{key}")
                if value <= 0:
                    c.fail(f"{where}.{key}", f"must be positive, got {value}")
                arr[i] = value

    if n > 1:  # robots are discs (radius: per robot, else the SPEC default 0.5 m)
        from scipy.spatial import cKDTree

        rad = np.where(np.isnan(limits["radius"]), DEFAULT_RADIUS_M, limits["radius"])
        pairs = cKDTree(r_xy).query_pairs(2.0 * rad.max(), output_type="ndarray")
        if len(pairs):
            gap = np.hypot(*(r_xy[pairs[:, 0]] - r_xy[pairs[:, 1]]).T) - rad[pairs].sum(axis=1)
            bad = np.flatnonzero(gap < 0)
            if len(bad):
                i, j = sorted(pairs[bad[0]])
                c.fail(f"robots[{j}]", f"overlaps robots[{i}] ({r_ids[j]!r} and {r_ids[i]!r} start "
                       f"{np.hypot(*(r_xy[i] - r_xy[j])):.3f} m apart, closer than their radii)")

    docks = c.entries(doc, "docks", allow_empty=True)
    d_xy = np.zeros((len(docks), 2))
    d_ids = []
    dock_seen: dict = {}
    for k, d in enumerate(docks):
        where = f"docks[{k}]"
        c.require(d, ("id", "x", "y"), where)
        d_ids.append(c.ident(d["id"], where + ".id", dock_seen))
        x, y = c.number(d["x"], where + ".x"), c.number(d["y"], where + ".y")
        c.on_floor(x, y, where, floor)
        d_xy[k] = (x, y)

    tasks = c.entries(doc, "tasks", allow_empty=True)
    m = len(tasks)
    t_arr = np.zeros(m)
    t_o = np.zeros((m, 2))
    t_d = np.zeros((m, 2))
    t_ids = []
    task_seen: dict = {}
    for i, t in enumerate(tasks):
        where = f"tasks[{i}]"
        c.require(t, ("id", "arrival", "origin", "destination"), where)
        t_ids.append(c.ident(t["id"], where + ".id", task_seen))
        a = c.number(t["arrival"], where + ".arrival")
        if a < 0:
            c.fail(where + ".arrival", f"must be >= 0, got {a}")
        if i and a < t_arr[i - 1]:
            c.fail(where + ".arrival", f"{a} is before the previous task's {t_arr[i - 1]} "
                   "(tasks must be sorted by arrival)")
        t_arr[i] = a
        t_o[i] = c.point(t["origin"], where + ".origin", floor)
        t_d[i] = c.point(t["destination"], where + ".destination", floor)
    return Scenario(floor=floor, robot_ids=r_ids, robot_xy=r_xy, robot_soc=r_soc,
                    robot_v_max=limits["v_max"], robot_a_max=limits["a_max"],
                    robot_radius=limits["radius"], dock_ids=d_ids, dock_xy=d_xy,
                    task_ids=t_ids, task_arrival=t_arr, task_origin=t_o, task_dest=t_d,
                    name=str(doc.get("name", "")))


def generate_scenario(*, dist: str, n_tasks: int, n_robots: int, seed: int,
                      gen: GeneratorConfig | None = None) -> Scenario:
    """Draw a scenario (SPEC.md): uniform coordinates, gaussian or uniform arrivals.

    Draw order, from ``numpy.random.default_rng(seed)``: robot positions (N, 2),
    task origins (M, 2), task destinations (M, 2), arrivals (M,). Arrivals are
    sorted stably; gaussian ones are clipped at 0.
    """
    gen = gen or GeneratorConfig()
    if dist not in ("gaussian", "uniform"):
        raise ScenarioError(f"dist must be 'gaussian' or 'uniform', got {dist!r}")
    if n_robots < 1 or n_tasks < 0:
        raise ScenarioError(f"need n_robots >= 1 and n_tasks >= 0, got {n_robots}, {n_tasks}")
    rng = np.random.default_rng(seed)
    floor = np.array([gen.floor_w_m, gen.floor_h_m])
    robot_xy = rng.uniform(0.0, 1.0, (n_robots, 2)) * floor
    # Robots are discs: one closer than min_robot_separation_m to an earlier robot is
    # redrawn (uniformly, in index order) until clear, so that no two start overlapping.
    sep2 = gen.min_robot_separation_m ** 2
    for j in range(1, n_robots):
        for _ in range(10_000):
            d2 = np.sum((robot_xy[:j] - robot_xy[j]) ** 2, axis=1)
            if d2.min() >= sep2:
                break
            robot_xy[j] = rng.uniform(0.0, 1.0, 2) * floor
        else:
            raise ScenarioError(f"cannot place {n_robots} robots {gen.min_robot_separation_m} m "
                                f"apart on a {floor[0]} x {floor[1]} m floor")
    origin = rng.uniform(0.0, 1.0, (n_tasks, 2)) * floor
    dest = rng.uniform(0.0, 1.0, (n_tasks, 2)) * floor
    if dist == "gaussian":
        arrival = np.clip(rng.normal(gen.gaussian_mean_s, gen.gaussian_std_s, n_tasks), 0.0, None)
    else:
        arrival = rng.uniform(gen.uniform_low_s, gen.uniform_high_s, n_tasks)
    order = np.argsort(arrival, kind="stable")
    nan = np.full(n_robots, np.nan)
    return Scenario(
        floor=(float(floor[0]), float(floor[1])),
        robot_ids=[f"r{i}" for i in range(n_robots)], robot_xy=robot_xy,
        robot_soc=np.full(n_robots, gen.initial_soc), robot_v_max=nan.copy(),
        robot_a_max=nan.copy(), robot_radius=nan.copy(),
        dock_ids=[f"d{k}" for k in range(len(gen.dock_x_m))],
        dock_xy=np.column_stack([gen.dock_x_m, gen.dock_y_m]).astype(float).reshape(-1, 2),
        task_ids=[f"t{i}" for i in range(n_tasks)], task_arrival=arrival[order],
        task_origin=origin[order], task_dest=dest[order],
        name=f"{dist}-{n_tasks}t-{n_robots}r-seed{seed}")


DEFAULT_SCENARIO = "default_scenario.json"


def default_scenario_path() -> str:
    """The scenario embedded in the package (gaussian, 505 tasks, 10 robots)."""
    return str(importlib.resources.files("mrta_ros") / "data" / DEFAULT_SCENARIO)
