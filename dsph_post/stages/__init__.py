"""Pipeline stages and the registry that runs only what a request needs.

Each stage module defines one :class:`Stage`: its name, the stages it needs, the
per-particle arrays it produces and a function ``run(ctx) -> StageOutput``. A request names
stages or output arrays; :func:`plan` resolves it to the stages to run, in dependency
order, each once. Later stages (vorticity, coherent, movement) plug in by adding a module
to :data:`STAGE_MODULES`.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import SettingsError
from ..frame import CaseConstants, Frame
from ..settings import Settings

#: Stage modules in this package, in a valid dependency order.
STAGE_MODULES = ("neighbours", "sequences", "discontinuities")


@dataclass
class StageOutput:
    """What a stage returns.

    ``result`` is for later stages; ``arrays`` are per-particle (length ``frame.n``) and go to
    the part's .vtp; ``stats`` are per-frame numbers for the summary row; ``tables`` are
    written as per-part CSVs (``<case>_NNNN_<name>.csv``).
    """

    result: Any = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, Any] = field(default_factory=dict)


@dataclass
class PartContext:
    """Everything the stages of one part share."""

    frame: Frame
    constants: CaseConstants
    settings: Settings
    results: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, Any] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Stage:
    """One pipeline stage."""

    name: str
    needs: tuple[str, ...]
    arrays: tuple[str, ...]
    run: Callable[[PartContext], StageOutput]
    doc: str = ""


def registry() -> dict[str, Stage]:
    """Every stage by name, in dependency order."""
    stages = {}
    for name in STAGE_MODULES:
        module = importlib.import_module(f"{__name__}.{name}")
        stage: Stage = module.STAGE
        stages[stage.name] = stage
    return stages


def plan(requests: Iterable[str] | None = None) -> list[Stage]:
    """The stages that ``requests`` (stage or array names; None: all) need, in order."""
    stages = registry()
    by_array = {a: s.name for s in stages.values() for a in s.arrays}
    wanted: set[str] = set()
    todo = list(stages) if requests is None else list(requests)
    if not todo:
        raise SettingsError("no stage requested")
    while todo:
        name = todo.pop()
        name = by_array.get(name, name)
        if name not in stages:
            known = ", ".join(list(stages) + sorted(by_array))
            raise SettingsError(f"unknown stage or array '{name}' (known: {known})")
        if name not in wanted:
            wanted.add(name)
            todo.extend(stages[name].needs)
    return [s for s in stages.values() if s.name in wanted]


def run_stages(ctx: PartContext, stages: list[Stage]) -> PartContext:
    """Run ``stages`` in order on one part, timing each."""
    for stage in stages:
        start = time.perf_counter()
        out = stage.run(ctx)
        ctx.seconds[stage.name] = time.perf_counter() - start
        ctx.results[stage.name] = out.result
        ctx.arrays.update(out.arrays)
        ctx.stats.update(out.stats)
        ctx.tables.update(out.tables)
    return ctx


def fluid_fill(n: int, centres: np.ndarray, values: np.ndarray, fill: Any) -> np.ndarray:
    """A per-particle array of length ``n``: ``values`` at ``centres``, ``fill`` elsewhere."""
    values = np.asarray(values)
    out = np.full((n,) + values.shape[1:], fill, dtype=values.dtype)
    out[centres] = values
    return out
