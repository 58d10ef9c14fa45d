"""Pipeline stages and the registry that runs only what a request needs.

Each stage module defines one :class:`Stage`: its name, the stages it needs, the
per-particle arrays and per-part statistics it produces, its own options (a dataclass whose
fields are the keys of the stage's section in the settings file) and a function
``run(ctx) -> StageOutput``; and what the rest of the tool shows of it: the labels of its
coded arrays (``paraview``), the statistics of the batch's closing line (``cli``) and the
quantities it adds to the particles followed across parts (:class:`TrackField`,
``tracks``). A request names stages or output arrays; :func:`plan` resolves it to the
stages to run, each once, ordered by their dependencies. A new stage plugs in by adding
its module to :data:`STAGE_MODULES` (or by :func:`register`); nothing else needs to know
about it (docs/extending.md).
"""

from __future__ import annotations

import importlib
import math
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..errors import SettingsError

if TYPE_CHECKING:  # pragma: no cover - the settings module reads the registry
    from ..frame import CaseConstants, Frame
    from ..settings import Settings

#: Stage modules in this package (the registry's order; :func:`plan` orders by dependencies).
STAGE_MODULES = (
    "neighbours",
    "sequences",
    "discontinuities",
    "kernel",
    "vorticity",
    "coherent",
    "movement",
)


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


class Timeline(Protocol):
    """The parts around the one being processed (stages that see the run, not only a part).

    Part numbers are those of the run, in every series it has (a PartVTK part between two
    bi4 parts counts); :func:`~dsph_post.batch.process_part` provides one per part.
    """

    def adjacent(self, step: int, same_series: bool = False) -> int | None:
        """The part ``step`` places after (``+1``) or before (``-1``) this one, or None.

        ``same_series``: only parts of the run's primary series count.
        """

    def time(self, part: int) -> float:
        """Physical time [s] of ``part``."""

    def positions(self, part: int) -> tuple[np.ndarray, np.ndarray]:
        """Idp (sorted) and positions ``(n, 3)`` of ``part``'s particles."""


@dataclass
class PartContext:
    """Everything the stages of one part share.

    ``timeline`` is None for a lone frame; stages that need other parts (``movement``)
    then raise a clear error.
    """

    frame: Frame
    constants: CaseConstants
    settings: Settings
    timeline: Timeline | None = None
    results: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, Any] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    #: Per-block results of the runner's shared pass (:func:`run_stages`), by stage name:
    #: ``(results, seconds)``, taken by the stage's ``ctx.blocks(func, name)``.
    passed: dict[str, tuple[list, float]] = field(default_factory=dict)

    def blocks(self, func: Callable[[Any, slice], Any], name: str | None = None) -> list:
        """``[func(lists, rows)]`` over the blocks of the part's neighbour lists, in order.

        The runner's, and the one way a stage reads the lists: ``lists`` is the
        :class:`~dsph_post.sph.neighbours.Neighbours` of the centre rows ``rows`` (a slice
        of ``0..n_centres``). Lists held whole are one block, the part's own; lists too
        large for the memory budget are built a block at a time, used and dropped before
        the next (docs/performance.md, "Memory budget"). A stage does not ask which: its
        per-row results are the same bit for bit either way.

        ``name``: the calling stage's, when ``func`` is what its :attr:`Stage.block_pass`
        makes: the runner may then have computed ``func`` already, in the one pass over the
        blocks that it shares between stages (one search a block, not one a stage), and its
        results are returned.
        """
        from .neighbours import each_block

        if name is not None and name in self.passed:
            return self.passed.pop(name)[0]
        return each_block(self.results["neighbours"], func)

    def of_block(self, name: str, lists: Any) -> Any:
        """Stage ``name``'s per-block value (:attr:`Stage.block`) for one block's ``lists``.

        Its held result when ``lists`` are the part's own lists held whole, else computed
        for this block (the sequences of a part in blocks are never held whole).
        """
        if lists is self.results.get("neighbours") and self.results.get(name) is not None:
            return self.results[name]
        return registry()[name].block(self, lists)


@dataclass(frozen=True)
class TrackField:
    """A per-particle quantity of a part that the particles followed across parts get.

    Each part's track sidecar holds it under ``key`` (dsph_post/tracks.py), and
    ``tracks.csv`` gets ``column``: for a ``"count"`` field (a flag), the number of parts
    in which the particle had it; for a ``"sum"`` field, its sum over the parts. The
    column is empty when a part of the folder lacks the field (its stage did not run).

    Attributes
    ----------
    key : str
        Its name in the sidecar.
    needs : tuple of str
        The stage arrays it is made from; without them the part has no such field.
    of : callable
        ``of(arrays) -> ndarray``: the field per particle (bool for a count, float for a
        sum) from the part's stage arrays.
    kind : {"count", "sum"}
    column : str
        Its column of ``tracks.csv``.
    vtp : bool
        Each ``.vtp`` also gets the column's value up to and including its part, as a
        per-particle array named ``column``.
    longest_run : str
        A count's second column: the longest run of consecutive parts with the flag ("":
        none).
    required : bool
        A part without the field has no sidecar (the particles are followed only when its
        stage ran).
    """

    key: str
    needs: tuple[str, ...]
    of: Callable[[dict[str, np.ndarray]], np.ndarray]
    kind: str
    column: str
    vtp: bool = False
    longest_run: str = ""
    required: bool = False


@dataclass(frozen=True)
class Stage:
    """One pipeline stage.

    Attributes
    ----------
    name : str
        The stage's name (also its section in the settings file).
    needs : tuple of str
        Stages whose ``result`` it reads.
    arrays : tuple of str
        The per-particle arrays it returns (checked by :func:`run_stages`).
    run : callable
        ``run(ctx) -> StageOutput``. A stage that reads the neighbour lists reads them
        through ``ctx.blocks(func)``, whether the part's lists are held whole or in blocks.
    doc : str
        One line for ``--help`` and the docs.
    options : type, optional
        A dataclass of the stage's options with their defaults; it may define
        ``validate()`` raising :class:`SettingsError`.
    stats : tuple of str
        The per-part statistics it may return (the summary columns it owns).
    reads_adjacent : bool
        It reads the parts around its own through ``ctx.timeline``, so their files are
        part of its inputs (a changed next part re-runs it).
    thresholds : tuple of (name, array, lower, upper)
        Named selections of its particles for viewers (``dsph-post paraview --threshold
        NAME`` keeps ``lower <= array <= upper``; ``upper`` None: no upper bound).
    labels : tuple of (array, code, label, (r, g, b))
        The codes of its categorical integer arrays: ``paraview`` colours the array by
        these categories, in this order, with these names and colours (0-1 each).
    closing : tuple of (stat, format) or callable
        What the batch's closing line says of the stage, in this order: a ``(stat,
        format)`` pair gives the median over parts of a summary statistic
        (``format.format(median)``, e.g. ``"{:.1f}% coherent"``; nothing when no part has
        a finite value); a callable ``closing(rows) -> list of str`` takes the parts'
        summary rows and returns its phrases itself (a statistic that is not one median:
        the movement's, one per dt). :func:`median_over_parts` helps.
    track : tuple of TrackField
        What it adds to the particles followed across parts (dsph_post/tracks.py).
    block : callable, optional
        ``block(ctx, lists) -> value``, instead of ``run``: a result that is a function of
        one block's neighbour lists alone, as large as the lists (the sequences). The
        runner holds it as the stage's result when the part's lists are held whole, and
        holds nothing (None) when they are in blocks; later stages read it for a block with
        ``ctx.of_block(name, lists)``, which computes it then.
    whole : callable, optional
        ``whole(settings) -> str``: the option of the stage that needs every list of the
        part at once ("": none), e.g. one noise level pooled over every sequence. For a
        part whose lists are in blocks the runner refuses it, with a message naming it,
        before the stage runs.
    block_pass : callable, optional
        ``block_pass(ctx) -> func`` (or None: nothing to compute): the per-block function
        ``func(lists, rows)`` that the stage's ``run`` hands to ``ctx.blocks(func, name)``,
        made from the results of ``block_needs`` alone and with no side effect. For a part
        whose lists are in blocks, the runner computes the ``func`` of every stage of the
        plan whose ``block_needs`` are done in one pass over the blocks when the first of
        them runs: the search of a block, most of a stage's time, is then done once for
        all of them instead of once a stage (the same functions of the same lists: the
        same bits).
    block_needs : tuple of str, optional
        The stages whose results ``block_pass`` reads (None: ``needs``).
    """

    name: str
    needs: tuple[str, ...]
    arrays: tuple[str, ...]
    run: Callable[[PartContext], StageOutput] | None = None
    doc: str = ""
    options: type | None = None
    stats: tuple[str, ...] = ()
    reads_adjacent: bool = False
    thresholds: tuple[tuple[str, str, float, float | None], ...] = ()
    labels: tuple[tuple[str, int, str, tuple[float, float, float]], ...] = ()
    closing: tuple[tuple[str, str] | Callable[[list[dict]], list[str]], ...] = ()
    track: tuple[TrackField, ...] = ()
    block: Callable[[PartContext, Any], Any] | None = None
    whole: Callable[[Settings], str] | None = None
    block_pass: Callable[[PartContext], Callable[[Any, slice], Any] | None] | None = None
    block_needs: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if (self.run is None) == (self.block is None):
            raise SettingsError(f"stage {self.name}: give it a run or a block function, one")


_REGISTRY: dict[str, Stage] = {}
#: Stages added by :func:`register`, after those of :data:`STAGE_MODULES`.
_ADDED: dict[str, Stage] = {}


def registry() -> dict[str, Stage]:
    """Every stage by name: those of :data:`STAGE_MODULES` in order, then any registered."""
    if not _REGISTRY:
        for name in STAGE_MODULES:
            module = importlib.import_module(f"{__name__}.{name}")
            stage: Stage = module.STAGE
            _REGISTRY[stage.name] = stage
    return {**_REGISTRY, **_ADDED}


def register(stage: Stage) -> Stage:
    """Add a stage from outside this package (a plug-in; docs/extending.md); returns it.

    It then runs, is planned and shown like the tool's own (in a ``--jobs`` worker too,
    when the worker is forked after this call). :class:`SettingsError` when a stage of
    that name exists, or when one of its arrays or statistics is another stage's.
    """
    stages = registry()
    if stage.name in stages:
        raise SettingsError(f"a stage named '{stage.name}' exists already")
    for other in stages.values():
        taken = (set(stage.arrays) & set(other.arrays)) | (set(stage.stats) & set(other.stats))
        if taken:
            raise SettingsError(
                f"stage {stage.name}: {', '.join(sorted(taken))} belong(s) to stage {other.name}"
            )
    _ADDED[stage.name] = stage
    return stage


def unregister(name: str) -> None:
    """Remove a stage :func:`register` added (tests)."""
    _ADDED.pop(name, None)


def thresholds() -> dict[str, tuple[str, float, float | None]]:
    """Every stage's named particle selections: ``{name: (array, lower, upper)}``."""
    return {t[0]: t[1:] for stage in registry().values() for t in stage.thresholds}


def labels() -> dict[str, dict[int, tuple[str, tuple[float, float, float]]]]:
    """Every stage's coded arrays: ``{array: {code: (label, rgb)}}`` (:attr:`Stage.labels`)."""
    out: dict[str, dict[int, tuple[str, tuple[float, float, float]]]] = {}
    for stage in registry().values():
        for array, code, text, rgb in stage.labels:
            out.setdefault(array, {})[code] = (text, rgb)
    return out


def median_over_parts(rows: list[dict], key: str) -> float:
    """The median of ``key`` over the summary rows with a finite number there (else NaN)."""
    values = [r[key] for r in rows if isinstance(r.get(key), int | float)]
    values = [v for v in values if math.isfinite(v)]
    return float(statistics.median(values)) if values else math.nan


def closing_phrases(rows: list[dict]) -> list[str]:
    """What the closing line says of the parts' ``rows``: every stage's :attr:`Stage.closing`.

    In registry order; a ``(stat, format)`` pair gives its median over the parts, or
    nothing when no part has a finite value.
    """
    phrases: list[str] = []
    for stage in registry().values():
        for item in stage.closing:
            if callable(item):
                phrases.extend(item(rows))
                continue
            key, text = item
            value = median_over_parts(rows, key)
            if math.isfinite(value):
                phrases.append(text.format(value))
    return phrases


def track_fields() -> list[TrackField]:
    """Every stage's track fields, in registry order (:attr:`Stage.track`)."""
    return [f for stage in registry().values() for f in stage.track]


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
            known = ", ".join(dict.fromkeys(list(stages) + sorted(by_array)))
            raise SettingsError(f"unknown stage or array '{name}' (known: {known})")
        if name not in wanted:
            wanted.add(name)
            todo.extend(stages[name].needs)
    ordered: list[Stage] = []
    placed: set[str] = set()
    pending = [s for s in stages.values() if s.name in wanted]
    while pending:
        ready = [s for s in pending if set(s.needs) <= placed]
        if not ready:
            names = ", ".join(s.name for s in pending)
            raise SettingsError(f"stages {names} depend on each other in a cycle")
        for stage in ready:
            ordered.append(stage)
            placed.add(stage.name)
        pending = [s for s in pending if s.name not in placed]
    return ordered


def run_stages(ctx: PartContext, stages: list[Stage]) -> PartContext:
    """Run ``stages`` in order on one part, timing each.

    A stage's time includes the search of the blocks of a shared pass that it started
    (:attr:`Stage.block_pass`); the other stages of the pass get the time of their own
    functions in it.
    """
    for k, stage in enumerate(stages):
        start = time.perf_counter()
        _refuse_in_blocks(ctx, stage)
        carried = _shared_pass(ctx, stage, stages[k:])
        if stage.name in ctx.passed:
            carried += ctx.passed[stage.name][1]
        out = stage.run(ctx) if stage.run is not None else _held_block(ctx, stage)
        ctx.passed.pop(stage.name, None)
        ctx.seconds[stage.name] = time.perf_counter() - start + carried
        _check_output(stage, out, ctx.frame.n)
        ctx.results[stage.name] = out.result
        ctx.arrays.update(out.arrays)
        ctx.stats.update(out.stats)
        ctx.tables.update(out.tables)
    return ctx


def _shared_pass(ctx: PartContext, stage: Stage, rest: list[Stage]) -> float:
    """The one pass over a part's blocks for ``stage`` and the stages after it that can share it.

    Only for lists in blocks (held whole, every stage reads the one block as it is), when
    ``stage`` has a :attr:`Stage.block_pass` not yet computed and at least one later stage
    of ``rest`` shares the pass (its ``block_needs`` done). Fills ``ctx.passed``; returns
    minus the seconds of the other stages' functions (``stage`` is charged the rest).
    """
    if stage.block_pass is None or stage.name in ctx.passed or _lists_in_blocks(ctx) is None:
        return 0.0
    funcs = {}
    for other in rest:
        needs = other.needs if other.block_needs is None else other.block_needs
        if other.block_pass is None or not all(n in ctx.results for n in needs):
            continue
        _refuse_in_blocks(ctx, other)
        func = other.block_pass(ctx)
        if func is not None:
            funcs[other.name] = func
    if stage.name not in funcs or len(funcs) < 2:
        return 0.0
    seconds = dict.fromkeys(funcs, 0.0)

    def every(lists, rows):
        out = {}
        for name, func in funcs.items():
            start = time.perf_counter()
            out[name] = func(lists, rows)
            seconds[name] += time.perf_counter() - start
        return out

    parts = ctx.blocks(every)
    for name in funcs:
        ctx.passed[name] = ([p[name] for p in parts], 0.0 if name == stage.name else seconds[name])
    return -sum(s for name, s in seconds.items() if name != stage.name)


def _lists_in_blocks(ctx: PartContext) -> Any:
    """The part's :class:`~dsph_post.stages.neighbours.NeighbourBlocks`, or None (whole)."""
    from .neighbours import NeighbourBlocks

    neigh = ctx.results.get("neighbours")
    return neigh if isinstance(neigh, NeighbourBlocks) else None


def _refuse_in_blocks(ctx: PartContext, stage: Stage) -> None:
    """:class:`SettingsError` when the stage's options need every list and they are in blocks."""
    if stage.whole is None:
        return
    blocks = _lists_in_blocks(ctx)
    what = stage.whole(ctx.settings) if blocks is not None else ""
    if what:
        raise blocks.refuse(what)


def _held_block(ctx: PartContext, stage: Stage) -> StageOutput:
    """A :attr:`Stage.block` stage's output: its value over the lists held whole, or None.

    In blocks nothing is held: a later stage computes a block's with ``ctx.of_block``.
    """
    if _lists_in_blocks(ctx) is not None:
        return StageOutput(result=None)
    return StageOutput(result=stage.block(ctx, ctx.results["neighbours"]))


def _check_output(stage: Stage, out: StageOutput, n: int) -> None:
    """A stage returns exactly the arrays it declares, one value per particle."""
    if set(out.arrays) != set(stage.arrays):
        got, want = sorted(out.arrays), sorted(stage.arrays)
        raise RuntimeError(f"stage {stage.name} returned arrays {got}, declares {want}")
    for name, arr in out.arrays.items():
        if np.shape(arr)[:1] != (n,):
            raise RuntimeError(
                f"stage {stage.name}: array {name} has shape {np.shape(arr)}, expected ({n}, ...)"
            )
    extra = set(out.stats) - set(stage.stats)
    if extra:
        raise RuntimeError(f"stage {stage.name} returned undeclared stats {sorted(extra)}")


def quantile_stats(values: np.ndarray, prefix: str, quantiles: dict[str, float]) -> dict:
    """``{prefix_name: percentile}`` of ``values`` but NaN (NaN when there are none).

    Infinite values rank beyond every finite one: a percentile whose interpolation reaches
    one is infinite (the max of a part with an overflowing value is inf, not the largest
    finite value); the others are those of the finite values' positions in the whole.
    """
    values = np.asarray(values, dtype=np.float64)
    values = values[~np.isnan(values)]
    if values.size == 0:
        return {f"{prefix}_{name}": float("nan") for name in quantiles}
    ordered = np.sort(values)
    if np.isfinite(ordered[0]) and np.isfinite(ordered[-1]):
        got = sorted_percentiles(ordered, list(quantiles.values()))
    else:
        got = [_percentile_with_infinities(ordered, q) for q in quantiles.values()]
    return {f"{prefix}_{name}": float(v) for name, v in zip(quantiles, got, strict=True)}


def sorted_percentiles(ordered: np.ndarray, q) -> np.ndarray:
    """``np.percentile(values, q)`` of finite ``values`` sorted as ``ordered``, bit for bit.

    numpy's default (``method="linear"``) with its operations in its order: the index
    ``(n - 1) q / 100``, its floor (the last value at or beyond ``n - 1``), the fraction
    ``gamma``, and ``a + (b - a) gamma``, or ``b - (b - a)(1 - gamma)`` when ``gamma >=
    0.5``. One sort serves every ``q`` where ``np.percentile`` partitions again each call:
    0.5-0.7 ms for 2,751 values against 0.05 for the sort (docs/performance.md).
    ``tests/test_stages_registry.py`` compares it with ``np.percentile`` as int64 views.
    """
    n = ordered.size
    index = (n - 1) * np.true_divide(np.asarray(q, dtype=np.float64), 100)
    below = np.floor(index)
    above = below + 1
    last = index >= n - 1
    below[last] = -1
    above[last] = -1
    below_i, above_i = below.astype(np.intp), above.astype(np.intp)
    gamma = index - below_i
    a, b = ordered[below_i], ordered[above_i]
    diff = b - a
    out = a + diff * gamma
    np.subtract(b, diff * (1 - gamma), out=out, where=gamma >= 0.5)
    return out


def _percentile_with_infinities(ordered: np.ndarray, q: float) -> float:
    """The linear percentile (numpy's) of sorted ``ordered``, infinite where it reaches one."""
    pos = q / 100 * (ordered.size - 1)
    i = int(np.floor(pos))
    frac = pos - i
    lo = float(ordered[i])
    if frac == 0 or i + 1 >= ordered.size:
        return lo
    hi = float(ordered[i + 1])
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return hi if np.isinf(hi) and hi > 0 else lo
    return lo + frac * (hi - lo)


def fluid_fill(n: int, centres: np.ndarray, values: np.ndarray, fill: Any) -> np.ndarray:
    """A per-particle array of length ``n``: ``values`` at ``centres``, ``fill`` elsewhere."""
    values = np.asarray(values)
    out = np.full((n,) + values.shape[1:], fill, dtype=values.dtype)
    out[centres] = values
    return out
