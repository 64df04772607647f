"""Task suites shaped like LIBERO's four, plus the paper's real-robot pilot.

A task is a scene (objects), a layout sampler (seeded initial state), a list of goals
(all must hold at once for success; the scripted expert achieves them in order), a
natural-language instruction and a step limit.  Conventions in instructions: "left" is
the robot's left (+y), "in front of" is nearer the robot (-x), "behind" is farther (+x).

Language matters: in `object`, `goal` and `long` all tasks of a suite share one scene and
one layout distribution, so only the instruction says what to do; in `spatial` two
identical cubes differ only by where they are.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sim.errors import UnknownSuiteError, UnknownTaskError
from sim.scene import ObjectSpec

# A layout maps object name -> (x_m, y_m, yaw_rad) on the table.
Layout = dict[str, tuple[float, float, float]]
LayoutSampler = Callable[[np.random.Generator], Layout]

# Radius (m) of each fixture's walls / rim around its centre, for placement clearances.
FIXTURE_RADIUS_M = {"bowl": 0.077, "plate": 0.07, "basket": 0.09, "box": 0.095, "zone": 0.05}
# An open gripper reaches 0.07 m to each side of what it grasps: keep that much room (+ margin).
GRIPPER_CLEARANCE_M = 0.075
MOVABLE_GAP_M = 0.1  # centre distance between two movable objects
TABLE_REGION_M = ((0.33, 0.68), (-0.26, 0.26))  # x range, y range objects are placed in


@dataclass(frozen=True)
class PlaceIn:
    """Object released inside a bowl, basket or box."""

    obj: str
    receptacle: str


@dataclass(frozen=True)
class PlaceOn:
    """Object released lying on the plate."""

    obj: str
    plate: str


@dataclass(frozen=True)
class StackOn:
    """Object released on top of another cube."""

    obj: str
    base: str


@dataclass(frozen=True)
class PushTo:
    """Object pushed along the table into the zone (never lifted)."""

    obj: str
    zone: str


Goal = PlaceIn | PlaceOn | StackOn | PushTo


def goal_site(goal: Goal) -> str:
    """The object a goal brings its `obj` to: the receptacle, plate, base cube or zone."""
    if isinstance(goal, PlaceIn):
        return goal.receptacle
    if isinstance(goal, PlaceOn):
        return goal.plate
    if isinstance(goal, StackOn):
        return goal.base
    if isinstance(goal, PushTo):
        return goal.zone
    raise TypeError(f"not a goal: {goal!r}")


@dataclass(frozen=True)
class Perturbation:
    """The pilot's dynamic variant: the target fixture slides during reaching."""

    body: str  # the mocap body that moves
    start_step_range: tuple[int, int]  # control step the motion starts at, inclusive bounds
    duration_steps: int  # how many control steps the slide lasts (cosine profile)
    max_displacement_m: float  # the slide's length is drawn in [min, max]
    min_displacement_m: float

    def __post_init__(self) -> None:
        lo, hi = self.start_step_range
        if not 0 <= lo <= hi:
            raise ValueError(f"Perturbation.start_step_range invalid: {self.start_step_range}")
        if self.duration_steps < 1:
            raise ValueError("Perturbation.duration_steps must be >= 1")
        if not 0 <= self.min_displacement_m <= self.max_displacement_m:
            raise ValueError("Perturbation displacement bounds invalid")


@dataclass(frozen=True)
class Task:
    """One task: what is on the table, where, what to achieve, what to say."""

    task_id: str  # "<suite>/<name>"
    instruction: str  # natural-language instruction given to the policy
    objects: tuple[ObjectSpec, ...]  # scene content
    layout: LayoutSampler  # seeded initial placement
    goals: tuple[Goal, ...]  # all must hold at once for success; the expert does them in order
    max_steps: int  # step limit (20 Hz control steps)
    perturbation: Perturbation | None = None  # only the pilot's dynamic variant
    description: str = field(default="")  # one line for docs / --help

    def __post_init__(self) -> None:
        if "/" not in self.task_id:
            raise ValueError(f"Task.task_id must be '<suite>/<name>', got {self.task_id!r}")
        if self.max_steps < 1:
            raise ValueError("Task.max_steps must be >= 1")
        names = {o.name for o in self.objects}
        for goal in self.goals:
            for ref in vars(goal).values():
                if ref not in names:
                    raise ValueError(f"{self.task_id}: goal {goal} names unknown object {ref!r}")

    @property
    def suite(self) -> str:
        return self.task_id.split("/", 1)[0]

    @property
    def name(self) -> str:
        return self.task_id.split("/", 1)[1]

    def kind_of(self, name: str) -> str:
        for obj in self.objects:
            if obj.name == name:
                return obj.kind
        raise KeyError(name)


def _scatter(rng: np.random.Generator, items: list[tuple[str, str]], placed: Layout,
             kinds: dict[str, str], region: tuple[tuple[float, float], tuple[float, float]] = TABLE_REGION_M,
             keep_out: Callable[[float, float], bool] | None = None) -> Layout:
    """Place (name, kind) items uniformly in region without footprint overlap (rejection)."""
    out = dict(placed)
    for name, kind in items:
        for _ in range(2000):
            x = rng.uniform(*region[0])
            y = rng.uniform(*region[1])
            if keep_out is not None and keep_out(x, y):
                continue
            if all(math.hypot(x - px, y - py) >= min_gap_m(kind, kinds[other])
                   for other, (px, py, _) in out.items()):
                out[name] = (x, y, _yaw(rng, kind))
                break
        else:
            raise RuntimeError(f"could not place {name} without overlap")
    return out


def min_gap_m(kind_a: str, kind_b: str) -> float:
    """Smallest centre distance two objects are placed at (room for the open gripper)."""
    fixture_a, fixture_b = kind_a in FIXTURE_RADIUS_M, kind_b in FIXTURE_RADIUS_M
    if fixture_a and fixture_b:
        return FIXTURE_RADIUS_M[kind_a] + FIXTURE_RADIUS_M[kind_b] + 0.01
    if fixture_a or fixture_b:
        fixture = kind_a if fixture_a else kind_b
        extra = 0.035 if fixture == "zone" else GRIPPER_CLEARANCE_M
        return FIXTURE_RADIUS_M[fixture] + extra
    return MOVABLE_GAP_M


def _yaw(rng: np.random.Generator, kind: str) -> float:
    if kind in ("cube", "bear"):
        return float(rng.uniform(-0.35, 0.35))
    if kind in ("bowl", "plate", "cylinder"):
        return float(rng.uniform(-math.pi, math.pi))
    return float(rng.uniform(-0.15, 0.15))


def _kinds(objects: tuple[ObjectSpec, ...]) -> dict[str, str]:
    return {o.name: o.kind for o in objects}


# --- spatial --------------------------------------------------------------------------

SPATIAL_OBJECTS = (
    ObjectSpec("cube_a", "cube", "red"),
    ObjectSpec("cube_b", "cube", "red"),
    ObjectSpec("bowl", "bowl", "grey"),
    ObjectSpec("plate", "plate", "white"),
)


def _spatial_left_right(rng: np.random.Generator) -> Layout:
    """Bowl mid-table, cube_a left (+y) and cube_b right of it, plate nearer the robot."""
    bx, by = rng.uniform(0.56, 0.62), rng.uniform(-0.05, 0.05)
    layout: Layout = {"bowl": (bx, by, _yaw(rng, "bowl"))}
    layout["cube_a"] = (bx + rng.uniform(-0.03, 0.03), by + rng.uniform(0.155, 0.175), _yaw(rng, "cube"))
    layout["cube_b"] = (bx + rng.uniform(-0.03, 0.03), by - rng.uniform(0.155, 0.175), _yaw(rng, "cube"))
    layout["plate"] = (rng.uniform(0.35, 0.38), rng.uniform(-0.08, 0.08), _yaw(rng, "plate"))
    return layout


def _spatial_front_back(rng: np.random.Generator) -> Layout:
    """Bowl to one side, cube_a in front of it (-x) and cube_b behind, plate on the other side."""
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    bx, by = rng.uniform(0.49, 0.53), side * rng.uniform(0.1, 0.14)
    layout: Layout = {"bowl": (bx, by, _yaw(rng, "bowl"))}
    layout["cube_a"] = (bx - rng.uniform(0.13, 0.15), by + rng.uniform(-0.03, 0.03), _yaw(rng, "cube"))
    layout["cube_b"] = (bx + rng.uniform(0.13, 0.15), by + rng.uniform(-0.03, 0.03), _yaw(rng, "cube"))
    layout["plate"] = (rng.uniform(0.45, 0.56), -side * rng.uniform(0.13, 0.18), _yaw(rng, "plate"))
    return layout


# --- object ---------------------------------------------------------------------------

OBJECT_OBJECTS = (
    ObjectSpec("red_cube", "cube", "red"),
    ObjectSpec("blue_cube", "cube", "blue"),
    ObjectSpec("yellow_cylinder", "cylinder", "yellow"),
    ObjectSpec("bear", "bear", "brown"),
    ObjectSpec("basket", "basket", "brown"),
)


def _object_layout(rng: np.random.Generator) -> Layout:
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    placed: Layout = {"basket": (rng.uniform(0.38, 0.44), side * rng.uniform(0.15, 0.18), _yaw(rng, "basket"))}
    items = [(o.name, o.kind) for o in OBJECT_OBJECTS if o.kind != "basket"]
    order = rng.permutation(len(items))
    return _scatter(rng, [items[i] for i in order], placed, _kinds(OBJECT_OBJECTS))


# --- goal -----------------------------------------------------------------------------

GOAL_OBJECTS = (
    ObjectSpec("red_cube", "cube", "red"),
    ObjectSpec("blue_cube", "cube", "blue"),
    ObjectSpec("bowl", "bowl", "white"),
    ObjectSpec("plate", "plate", "white"),
    ObjectSpec("green_zone", "zone", "zone"),
)


def _goal_layout(rng: np.random.Generator) -> Layout:
    """Red cube with the green zone 15-18 cm behind it (+x) and a clear corridor between."""
    rx, ry = rng.uniform(0.4, 0.45), rng.uniform(-0.12, 0.12)
    zx, zy = rx + rng.uniform(0.15, 0.18), ry + rng.uniform(-0.02, 0.02)
    placed: Layout = {"red_cube": (rx, ry, _yaw(rng, "cube")), "green_zone": (zx, zy, 0.0)}

    def corridor(x: float, y: float) -> bool:  # keep the push path and the gripper's approach free
        return rx - 0.12 < x < zx + 0.1 and abs(y - ry) < 0.11

    items = [("bowl", "bowl"), ("plate", "plate"), ("blue_cube", "cube")]
    order = rng.permutation(len(items))
    return _scatter(rng, [items[i] for i in order], placed, _kinds(GOAL_OBJECTS), keep_out=corridor)


# --- long -----------------------------------------------------------------------------

LONG_OBJECTS = (
    ObjectSpec("red_cube", "cube", "red"),
    ObjectSpec("blue_cube", "cube", "blue"),
    ObjectSpec("bowl", "bowl", "white"),
    ObjectSpec("plate", "plate", "white"),
    ObjectSpec("basket", "basket", "brown"),
)


def _long_layout(rng: np.random.Generator) -> Layout:
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    placed: Layout = {"basket": (rng.uniform(0.38, 0.44), side * rng.uniform(0.16, 0.18), _yaw(rng, "basket"))}
    items = [("bowl", "bowl"), ("plate", "plate"), ("red_cube", "cube"), ("blue_cube", "cube")]
    return _scatter(rng, items, placed, _kinds(LONG_OBJECTS))


# --- pilot ----------------------------------------------------------------------------

PILOT_OBJECTS = (ObjectSpec("bear", "bear", "brown"), ObjectSpec("box", "box", "grey"))
PILOT_BOX_REGION_M = ((0.42, 0.6), (-0.16, 0.16))  # box centre region before any displacement


def _pilot_layout(rng: np.random.Generator) -> Layout:
    box_side = 1.0 if rng.uniform() < 0.5 else -1.0
    box = (rng.uniform(*PILOT_BOX_REGION_M[0]), box_side * rng.uniform(0.1, 0.16), _yaw(rng, "box"))
    placed: Layout = {"box": box}
    return _scatter(rng, [("bear", "bear")], placed, _kinds(PILOT_OBJECTS),
                    region=((0.38, 0.62), (-0.2, 0.2)))


PILOT_PERTURBATION = Perturbation(body="box", start_step_range=(6, 16), duration_steps=10,
                                  max_displacement_m=0.10, min_displacement_m=0.05)


def _build_tasks() -> dict[str, Task]:
    tasks: list[Task] = []
    spatial = [
        ("pick_cube_left_of_bowl_onto_plate", "left of", "cube_a", _spatial_left_right),
        ("pick_cube_right_of_bowl_onto_plate", "right of", "cube_b", _spatial_left_right),
        ("pick_cube_in_front_of_bowl_onto_plate", "in front of", "cube_a", _spatial_front_back),
        ("pick_cube_behind_bowl_onto_plate", "behind", "cube_b", _spatial_front_back),
    ]
    for name, relation, cube, sampler in spatial:
        tasks.append(Task(f"spatial/{name}", f"pick up the cube {relation} the bowl and place it on the plate",
                          SPATIAL_OBJECTS, sampler, (PlaceOn(cube, "plate"),), max_steps=250))
    for obj, words in (("red_cube", "red cube"), ("blue_cube", "blue cube"),
                       ("yellow_cylinder", "yellow cylinder"), ("bear", "toy bear")):
        tasks.append(Task(f"object/pick_{obj}_into_basket", f"pick up the {words} and place it in the basket",
                          OBJECT_OBJECTS, _object_layout, (PlaceIn(obj, "basket"),), max_steps=250))
    goal = [
        ("put_red_cube_in_bowl", "put the red cube in the bowl", PlaceIn("red_cube", "bowl"), 250),
        ("put_red_cube_on_plate", "put the red cube on the plate", PlaceOn("red_cube", "plate"), 250),
        ("stack_red_cube_on_blue_cube", "stack the red cube on the blue cube", StackOn("red_cube", "blue_cube"), 250),
        ("push_red_cube_to_green_zone", "push the red cube into the green zone", PushTo("red_cube", "green_zone"), 250),
    ]
    for name, text, g, steps in goal:
        tasks.append(Task(f"goal/{name}", text, GOAL_OBJECTS, _goal_layout, (g,), max_steps=steps))
    long = [
        ("put_both_cubes_in_basket", "put both the red cube and the blue cube in the basket",
         (PlaceIn("red_cube", "basket"), PlaceIn("blue_cube", "basket"))),
        ("put_red_cube_in_bowl_and_blue_cube_on_plate", "put the red cube in the bowl and the blue cube on the plate",
         (PlaceIn("red_cube", "bowl"), PlaceOn("blue_cube", "plate"))),
        ("put_blue_cube_in_bowl_and_red_cube_on_plate", "put the blue cube in the bowl and the red cube on the plate",
         (PlaceIn("blue_cube", "bowl"), PlaceOn("red_cube", "plate"))),
        ("put_red_cube_on_plate_and_stack_blue_cube_on_it", "put the red cube on the plate and stack the blue cube on it",
         (PlaceOn("red_cube", "plate"), StackOn("blue_cube", "red_cube"))),
    ]
    for name, text, goals in long:
        tasks.append(Task(f"long/{name}", text, LONG_OBJECTS, _long_layout, goals, max_steps=500))
    for variant, perturbation in (("static", None), ("dynamic", PILOT_PERTURBATION)):
        tasks.append(Task(f"pilot/bear_in_box_{variant}", "put the toy bear into the box", PILOT_OBJECTS,
                          _pilot_layout, (PlaceIn("bear", "box"),), max_steps=300, perturbation=perturbation))
    return {t.task_id: t for t in tasks}


TASKS: dict[str, Task] = _build_tasks()
SUITES: tuple[str, ...] = ("spatial", "object", "goal", "long", "pilot")


def get_task(task_id: str) -> Task:
    """The task with this id, or UnknownTaskError listing the valid ids."""
    try:
        return TASKS[task_id]
    except KeyError:
        raise UnknownTaskError(
            f"unknown task {task_id!r}; valid tasks: {', '.join(sorted(TASKS))}"
        ) from None


def suite_tasks(suite: str) -> list[Task]:
    """The tasks of a suite in definition order, or UnknownSuiteError listing the suites."""
    if suite not in SUITES:
        raise UnknownSuiteError(f"unknown suite {suite!r}; valid suites: {', '.join(SUITES)}")
    return [t for t in TASKS.values() if t.suite == suite]
