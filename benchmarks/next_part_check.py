"""The table of movement's next-part check (``stages/movement.py``, :func:`next_part_note`).

For every shared real run (``$DSPH_DATA``, default ../shared/dualsphysics) with more than
one part, every source it offers (the default discovery, then each series by ``--source``)
and both ``movement.next_part`` modes, every part is paired with the next part the
``movement`` stage reads for it (:class:`~dsph_post.timeline.RunTimeline`, as a batch does;
a pair met twice is counted once). Each pair gives the two statistics of
:func:`~dsph_post.stages.movement.next_part_misfit` for:

- ``honest``: the next part as written;
- ``wrong``: its positions permuted (seeded), reversed, or rotated by half a part over its
  sorted Idp (the Idp name other particles);
- ``other``: another case's part of the same dimension in place of the next part (its
  part of the same number, or its last), matched by Idp.

Prints, per run and source, the honest maximum and the wrong / other minimum of each
statistic, as the RST rows of the docstring's table, then the margins to the thresholds.

Usage: ``python -m benchmarks.next_part_check``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dsph_post.errors import InputError
from dsph_post.io.discover import discover
from dsph_post.stages.movement import (
    NEXT_PART_MISFIT,
    NEXT_PART_RANDOM,
    _min_image,
    next_part_misfit,
)
from dsph_post.timeline import RunTimeline


def _data() -> Path:
    root = Path(__file__).resolve().parents[1]
    return Path(os.environ.get("DSPH_DATA", root.parent / "shared" / "dualsphysics"))


def _sources(folder: Path) -> list[str | None]:
    run = discover(folder)
    names: list[str | None] = [None]
    for series in run.series:
        for name in (series.fmt, series.prefix):
            if name not in names:
                names.append(name)
    return names


def _wrong(idp: np.ndarray, pos: np.ndarray):
    rng = np.random.default_rng(1)
    yield "permuted", idp, pos[rng.permutation(pos.shape[0])]
    yield "reversed", idp, pos[::-1]
    yield "rotated", idp, np.roll(pos, pos.shape[0] // 2, axis=0)


def _lone_parts(data: Path) -> dict[str, tuple[int, list]]:
    """Each case's bi4 parts (``{case: (dim, [(number, idp, pos)])}``), for the ``other`` rows."""
    out: dict[str, tuple[int, list]] = {}
    for folder in sorted(p for p in data.iterdir() if p.is_dir()):
        try:
            run = discover(folder, source="bi4")
        except InputError:
            continue
        frames = []
        for entry in run.parts:
            frame = run.load(entry, merge=False)
            frames.append((entry.number, frame.idp, frame.pos))
        out.setdefault(run.case_name, (run.constants.dim, []))[1].extend(frames)
    return out


def _old_ratio(frame, const, dt, idp_next, pos_next) -> float:
    """The test before: median ``|d| / (|v| dt + |g| dt^2/2 + h)`` (above 0.5 said)."""
    fluid = np.flatnonzero(frame.fluid)
    where = np.minimum(np.searchsorted(idp_next, frame.idp[fluid]), idp_next.size - 1)
    found = idp_next[where] == frame.idp[fluid]
    rows = fluid[found]
    d = pos_next[where[found]] - frame.pos[rows]
    if const.dim == 2:
        d[:, 1] = 0.0
    d = _min_image(d, const.periodic, const.dim)
    speed = np.linalg.norm(frame.vel[rows], axis=1)
    allowed = speed * dt + 0.5 * float(np.linalg.norm(const.gravity)) * dt * dt + const.h
    return float(np.median(np.linalg.norm(d, axis=1) / allowed))


def measure(data: Path) -> list[dict]:
    others = _lone_parts(data)
    rows = []
    for folder in sorted(p for p in data.iterdir() if p.is_dir()):
        try:
            sources = _sources(folder)
        except InputError:
            continue
        for source in sources:
            run = discover(folder, source=source)
            if len(run.parts) < 2:
                continue
            const = run.constants
            seen, stats = set(), {"honest": [], "wrong": [], "other": []}
            for entry in run.parts:
                frame = None
                for same in (False, True):
                    timeline = RunTimeline(run, entry)
                    nxt = timeline.adjacent(+1, same)
                    if nxt is None or (entry.path, nxt) in seen:
                        continue
                    seen.add((entry.path, nxt))
                    dt = timeline.time(nxt) - timeline.time(entry.number)
                    if not (math.isfinite(dt) and dt > 0):
                        continue
                    frame = frame or run.load(entry)
                    idp, pos = timeline.positions(nxt)
                    cases = [("honest", idp, pos)]
                    cases += [("wrong", i, p) for _, i, p in _wrong(idp, pos)]
                    for case, (dim, parts) in others.items():
                        if case != run.case_name and dim == const.dim:
                            number, i, p = min(parts, key=lambda t: (abs(t[0] - nxt), -t[0]))
                            cases.append(("other", i, p))
                    for kind, i, p in cases:
                        got = next_part_misfit(frame, const, dt, i, p)
                        if got is not None:
                            stats[kind].append(got + (_old_ratio(frame, const, dt, i, p),))
            if not stats["honest"]:
                continue
            key = (folder.name, tuple(len(v) for v in stats.values()), repr(stats["honest"]))
            same = [r for r in rows if r["key"] == key]
            if same:  # another name of the same series (bi4 and Part): one row
                same[0]["source"] += f", {source}"
                continue
            rows.append(
                dict(
                    key=key,
                    run=folder.name,
                    source=source or "default",
                    pairs=len(stats["honest"]),
                    **{
                        f"{kind}_{k}": np.array([s[k] for s in stats[kind]])
                        for kind in stats
                        for k in (0, 1, 2)
                    },
                )
            )
    return rows


def main() -> None:
    rows = measure(_data())
    print("run | source | pairs | misfit: honest max, wrong min, other min | random: the same")
    for r in rows:
        cells = [f"{r['run']:<36}", f"{r['source']:<25}", f"{r['pairs']:>5}"]
        for k in (0, 1):
            honest = float(r[f"honest_{k}"].max())
            wrong = float(r[f"wrong_{k}"].min()) if r[f"wrong_{k}"].size else math.nan
            other = float(r[f"other_{k}"].min()) if r[f"other_{k}"].size else math.nan
            cells += [f"{v:<6.3g}" if v == v else "-     " for v in (honest, wrong, other)]
        print("  ".join(cells))
    # the margins: over the pairs that pass the other statistic's threshold
    for r in rows:
        both_honest = np.minimum(r["honest_0"] / NEXT_PART_MISFIT, r["honest_1"] / NEXT_PART_RANDOM)
        bad0 = np.concatenate([r["wrong_0"], r["other_0"]])
        bad1 = np.concatenate([r["wrong_1"], r["other_1"]])
        both_bad = np.minimum(bad0 / NEXT_PART_MISFIT, bad1 / NEXT_PART_RANDOM)
        said = int(np.count_nonzero(both_bad > 1))
        print(
            f"{r['run']} {r['source']}: honest said {int(np.count_nonzero(both_honest > 1))} "
            f"of {both_honest.size} (largest {both_honest.max():.3g} x the thresholds); "
            f"wrong/other said {said} of {both_bad.size} (smallest {both_bad.min():.3g} x)"
        )
    print(f"thresholds: misfit {NEXT_PART_MISFIT}, random {NEXT_PART_RANDOM}")
    for r in rows:
        bad = np.concatenate([r["wrong_2"], r["other_2"]])
        print(
            f"the test before (said above 0.5), {r['run']} {r['source']}: "
            f"honest max {float(r['honest_2'].max()):.3g}, wrong/other min {bad.min():.3g}"
        )


if __name__ == "__main__":
    main()
