"""Settings-file fuzzing (issue 27, deliverable 5): a clear message or valid settings, always.

The full default settings file (every section and key, as the README lists them) is
mutated by a seeded numpy RNG: a value replaced by a hostile one (integers of 400 digits
and around 2^63, nan, inf, denormals, the bounds and just past them, strings, NUL
characters, arrays, tables, dates, booleans), several values at once, an unknown or
misspelled key or section, a key repeated, a section given as a value, a sub-table, and
text damage (bit flips, truncation, byte runs inserted or written over, non-UTF-8 bytes, a
BOM, CRLF, an empty file). Each case is written under ``tmp_path`` and read by
:func:`~dsph_post.settings.load_settings`, as ``--settings`` does.

Every case must end in exactly one of two ways:

* *accepted*: settings whose every value is what the README documents (the rules are this
  file's own, :func:`_check_accepted`: numbers finite and in range, choices among those
  listed, no NUL);
* *SettingsError* whose message starts with the file's path and, when the file is valid
  TOML and the mutation named a key, names that key (``section.key``).

Anything else fails: another exception (a traceback), any warning, a case longer than
:data:`CASE_SECONDS`. Case ``k`` is rebuilt alone from ``default_rng([SEED, k])``.
:func:`test_accepted_hostile_settings_run_every_stage` then runs accepted hostile settings
through every stage of a small synthetic run, where a value the checks let through would
crash or warn. ``python tests/test_fuzz_settings.py`` prints the table of
docs/reliability.md.
"""

from __future__ import annotations

import functools
import math
import signal
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dsph_post.errors import InputError, SettingsError
from dsph_post.settings import Settings, load_settings
from dsph_post.sph.neighbours import default_memory_limit

#: The master seed of the fuzzer.
SEED = 20261221
#: Cases of the settings fuzz (the issue asks for at least 2,000).
CASES = 2400
#: A case taking longer than this fails (a hang).
CASE_SECONDS = 5.0

#: What the README documents, checked on every accepted file: the allowed strings of a key
#: (None: any string without NUL) and the closed / open range of a number.
CHOICES: dict[str, tuple[str, ...] | None] = {
    "input.source": None,
    "input.case": None,
    "output.compressor": ("lz4", "zlib", "none"),
    "run.scheduler": None,
    "discontinuities.sigma": ("particle", "pooled"),
    "discontinuities.fdr_quantile": ("normal", "t", "calibrated"),
    "discontinuities.coefficients": ("inside", "all"),
    "discontinuities.method": ("step", "paper"),
    "discontinuities.fit": ("linear", "quadratic"),
    "kernel.name": ("case", "wendland", "cubic", "quadratic"),
    "kernel.constants": ("dualsphysics", "exact"),
    "vorticity.source": ("sph", "file"),
    "vorticity.volume": ("centre", "neighbour"),
    "coherent.transform": ("scattered", "grid"),
    "coherent.wavelet": ("sym3", "bior1.3"),
    "coherent.grid_details": ("occupied", "all"),
    "coherent.variance": ("subset", "all"),
    "movement.select": ("coherent", "discontinuous"),
    "movement.next_part": ("any", "same_series"),
    "movement.segment_norm": ("analytic", "shepard"),
    "movement.split": ("median", "height"),
    "movement.hist_range": ("data", "fixed"),
    "coherent.cell": ("auto",),  # or a number of dp (RANGES)
}
PHYSICAL_GIB = 2 * default_memory_limit() / 2**30
#: ``key: (low, high, low open, high open)``; None: unbounded on that side.
RANGES: dict[str, tuple[float | None, float | None, bool, bool]] = {
    "run.jobs": (1, 1024, False, False),
    "neighbours.memory_limit_gib": (0, PHYSICAL_GIB, False, False),
    "neighbours.chunk_entries": (0, 2**53, False, False),
    "discontinuities.q": (0, 1, True, True),
    "coherent.c": (0, None, True, False),
    "coherent.tol": (0, 1, True, True),
    "coherent.max_iter": (1, 10_000, False, False),
    "movement.alpha": (None, 1e3, False, False),
    "movement.split_height": (None, None, False, False),
    "movement.hist_max": (0, None, True, False),
    "movement.bins": (1, 10_000, False, False),
    "movement.control_seed": (0, 2**63 - 1, False, False),
    "coherent.cell": (0, None, True, False),
}

#: Hostile values as TOML text, by the kind of key they are aimed at (any key gets any).
NUMBERS = [
    "1" + "0" * 400, "-1" + "0" * 400, str(2**63), str(2**63 - 1), str(-(2**63)),
    str(-(2**63) - 1), str(2**53 + 1), "0", "-0", "1", "-1", "2", "1024", "1025", "10000",
    "10001", "1000000", "1e9", "0.0", "-0.0", "1.0", "-1.0", "1e308", "1.7976931348623157e308",
    "-1e308", "1e-320", "5e-324", "-5e-324", "1e-300", "0.999999999", "1.0000001", "1e3",
    "1000.0000001", "0.5", "2.0", "nan", "+nan", "-nan", "inf", "+inf", "-inf", "0x10",
    "0o17", "0b101", "1_000", "4.5", "1e1000",
]  # fmt: skip
OTHERS = [
    '""', '" "', '"x"', '"lz4"', '"zlib"', '"local"', '"tcp://host:8786"', '"grid"',
    '"height"', '"discontinuous"', '"t"', '"calibrated"', '"pooled"', '"all"', '"cubic"',
    '"quadratic"', '"reference"', '"kdtree"', '"file"', '"neighbour"', '"shepard"',
    '"same_series"', '"bior1.3"', '"exact"', '"a\\u0000b"', '"\\u00e9t\\u00e9"', '"1e9"',
    '"nan"', "'''multi\nline'''", '"' + "x" * 5000 + '"', "true", "false", "[]", "[1, 2]",
    '["a"]', "{}", "{ a = 1 }", "1979-05-27", "1979-05-27T07:32:00Z", "07:32:00",
]  # fmt: skip
TEXT_MUTATIONS = ("flip", "truncate", "insert", "overwrite", "bytes", "bom", "crlf", "empty")
KEY_MUTATIONS = ("unknown_key", "unknown_section", "repeat_key", "section_value", "subtable")
MUTATIONS = ("value", "values") + KEY_MUTATIONS + TEXT_MUTATIONS
#: Mutations that leave a valid file (CRLF line ends, a UTF-8 BOM, nothing set).
VALID_MUTATIONS = ("bom", "crlf", "empty")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)


@functools.cache
def _default_lines() -> tuple[tuple[str | None, str | None, str], ...]:
    lines: list[tuple[str | None, str | None, str]] = []
    for section, table in Settings().to_dict().items():
        lines.append((section, None, f"[{section}]"))
        for key, value in table.items():
            lines.append((section, key, f"{key} = {_toml_value(value)}"))
    return tuple(lines)


def default_lines() -> list[tuple[str | None, str | None, str]]:
    """The default settings file as ``(section, key, line)`` (``key`` None: a header)."""
    return list(_default_lines())


def _numeric_keys() -> set[str]:
    return set(RANGES)


def make_case(k: int) -> tuple[str, bytes, set[str]]:
    """Case ``k``: ``(mutation, file bytes, keys whose value was replaced)``."""
    rng = np.random.default_rng([SEED, k])
    lines = default_lines()
    mutation = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
    keyed = [i for i, (_, key, _) in enumerate(lines) if key is not None]
    touched: set[str] = set()

    def hostile(name: str) -> str:
        pool = NUMBERS if (name in _numeric_keys() and rng.random() < 0.7) else NUMBERS + OTHERS
        return pool[int(rng.integers(len(pool)))]

    if mutation in ("value", "values"):
        count = 1 if mutation == "value" else int(rng.integers(2, 6))
        for i in rng.choice(keyed, size=min(count, len(keyed)), replace=False):
            section, key, _ = lines[i]
            lines[i] = (section, key, f"{key} = {hostile(f'{section}.{key}')}")
            touched.add(f"{section}.{key}")
    elif mutation == "unknown_key":
        i = int(rng.choice(keyed))
        section, key, line = lines[i]
        name = key + "_" if rng.random() < 0.5 or len(key) < 2 else key[:-1]
        lines.insert(i + 1, (section, name, f"{name} = 1"))
        touched.add(f"{section}.{name}")
    elif mutation == "unknown_section":
        name = ["movment", "Movement", "outputs", "kernel2", "neighbor", ""][int(rng.integers(6))]
        header = name or '""'
        lines.append((name, None, f"[{header}]"))
        lines.append((name, "x", "x = 1"))
    elif mutation == "repeat_key":
        i = int(rng.choice(keyed))
        lines.insert(i + 1, lines[i])
    elif mutation == "section_value":
        sections = list(dict.fromkeys(sec for sec, _, _ in lines))
        section = sections[int(rng.integers(len(sections)))]
        lines = [ln for ln in lines if ln[0] != section]
        lines.insert(0, (None, section, f"{section} = {hostile('')}"))
    elif mutation == "subtable":
        i = int(rng.choice(keyed))
        section, key, _ = lines[i]
        lines.append((section, None, f"[{section}.{key}]"))
        lines.append((section, "x", "x = 1"))
    text = "\n".join(line for _, _, line in lines) + "\n"
    data = text.encode("utf-8")
    if mutation == "flip":
        buf = bytearray(data)
        for _ in range(int(rng.integers(1, 9))):
            at = int(rng.integers(len(buf)))
            buf[at] ^= 1 << int(rng.integers(8))
        data = bytes(buf)
    elif mutation == "truncate":
        data = data[: int(rng.integers(len(data)))]
    elif mutation in ("insert", "overwrite"):
        at = int(rng.integers(len(data)))
        run = bytes(rng.integers(0, 256, int(rng.integers(1, 16)), dtype=np.uint8))
        if rng.random() < 0.5:
            run = bytes(rng.choice(list(b'=[]"\n#.,{} 0123456789e-+'), len(run)))
        end = at if mutation == "insert" else at + len(run)
        data = data[:at] + run + data[end:]
    elif mutation == "bytes":
        at = int(rng.integers(len(data)))
        data = data[:at] + bytes([0x80 + int(rng.integers(0x80))]) + data[at:]
    elif mutation == "bom":
        data = b"\xef\xbb\xbf" + data
    elif mutation == "crlf":
        data = data.replace(b"\n", b"\r\n")
    elif mutation == "empty":
        data = [b"", b" ", b"\n\n", b"# nothing\n"][int(rng.integers(4))]
    return mutation, data, touched


def _check_accepted(settings: Settings) -> list[str]:
    """What is wrong with accepted settings by the README's rules (empty: nothing)."""
    wrong = []
    for section, table in settings.to_dict().items():
        for key, value in table.items():
            name = f"{section}.{key}"
            if isinstance(value, str):
                allowed = CHOICES.get(name)
                if "\0" in value or (allowed is not None and value not in allowed):
                    wrong.append(f"{name} = {value!r}")
            elif isinstance(value, bool):
                continue
            elif isinstance(value, int | float):
                if isinstance(value, float) and not math.isfinite(value):
                    wrong.append(f"{name} = {value!r}")
                    continue
                low, high, open_low, open_high = RANGES.get(name, (None, None, False, False))
                if low is not None and (value <= low if open_low else value < low):
                    wrong.append(f"{name} = {value!r} below {low}")
                if high is not None and (value >= high if open_high else value > high):
                    wrong.append(f"{name} = {value!r} above {high}")
            else:
                wrong.append(f"{name} has type {type(value).__name__}")
    if settings.discontinuities.fdr_quantile == "calibrated":
        if settings.discontinuities.coefficients != "inside":
            wrong.append("calibrated fdr_quantile with coefficients 'all'")
    if settings.run.scheduler and not settings.run.scheduler.strip():
        wrong.append("a blank scheduler")
    return wrong


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout()


def run_case(k: int, folder: Path) -> tuple[str, str, str]:
    """``(mutation, outcome, detail)``: outcome ``accepted``, ``refused`` or ``FAILED``."""
    mutation, data, touched = make_case(k)
    path = folder / f"case_{k:05d}.toml"
    path.write_bytes(data)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            settings = load_settings(path)
    except SettingsError as exc:
        msg = str(exc)
        if not msg.startswith(f"{path}: "):
            return mutation, "FAILED", f"message does not start with the file: {msg[:200]}"
        if mutation in ("value", "unknown_key") and touched and not any(t in msg for t in touched):
            return mutation, "FAILED", f"message names none of {sorted(touched)}: {msg[:200]}"
        if len(msg) > 2000:
            return mutation, "FAILED", f"message of {len(msg)} characters"
        return mutation, "refused", msg
    except _Timeout:
        return mutation, "FAILED", f"longer than {CASE_SECONDS} s"
    except BaseException as exc:  # noqa: BLE001 - any other exception is the failure
        return mutation, "FAILED", f"{type(exc).__name__}: {exc!s:.200}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        path.unlink()
    wrong = _check_accepted(settings)
    if wrong:
        return mutation, "FAILED", "accepted " + "; ".join(wrong)
    return mutation, "accepted", ""


def fuzz(folder: Path, cases: int = CASES) -> list[tuple[int, str, str, str]]:
    return [(k, *run_case(k, folder)) for k in range(cases)]


def test_the_unmutated_file_is_every_default(tmp_path: Path):
    path = tmp_path / "defaults.toml"
    path.write_text("\n".join(line for _, _, line in default_lines()) + "\n")
    assert load_settings(path).to_dict() == Settings().to_dict()
    assert _check_accepted(Settings()) == []


def test_the_cases_are_reproducible():
    for k in (0, 17, 1999):
        assert make_case(k) == make_case(k)
    assert len({make_case(k)[1] for k in range(200)}) > 120  # bom, crlf and empty repeat


@pytest.mark.slow
def test_fuzz_settings_files(tmp_path: Path):
    results = fuzz(tmp_path)
    failures = [r for r in results if r[2] == "FAILED"]
    counts = Counter((r[1], r[2]) for r in results)
    assert len(results) >= 2000
    for mutation in MUTATIONS:  # every mutation ran, and damage was refused
        if mutation in VALID_MUTATIONS:
            assert counts[(mutation, "accepted")] > 0 == counts[(mutation, "refused")], mutation
        else:
            assert counts[(mutation, "refused")] > 0, mutation
    assert counts[("value", "accepted")] > 0  # the hostile pool holds valid values too
    assert not failures, "\n".join(f"case {k} ({m}): {d}" for k, m, _, d in failures[:20])


#: Hostile values the checks accept, run through every stage below.
EDGE_VALUES: list[dict[str, dict[str, Any]]] = [
    {"movement": {"hist_max": 1e-30, "bins": 10_000}},
    {"movement": {"hist_max": 1e300, "bins": 1, "alpha": 1e3, "split": "height"}},
    {"movement": {"split": "height", "split_height": -1e300, "alpha": -1e300}},
    {"movement": {"split": "height", "split_height": 1e300, "select": "discontinuous"}},
    {"movement": {"alpha": 0.0, "tensile": True, "segment_norm": "shepard"}},
    {"coherent": {"c": 5e-324, "tol": 5e-324, "max_iter": 10_000}},
    {"coherent": {"c": 1.7e308, "tol": 0.999999999, "max_iter": 1}},
    {"coherent": {"transform": "grid", "c": 1e300, "wavelet": "bior1.3", "grid_details": "all"}},
    {"discontinuities": {"q": 1e-12, "sigma": "pooled", "fdr_quantile": "t"}},
    {"discontinuities": {"q": 0.9999999999999999, "fdr_quantile": "calibrated"}},
    {"discontinuities": {"q": 0.5, "coefficients": "all"}},
    {"neighbours": {"chunk_entries": 1, "memory_limit_gib": 1e-300}},
    {"neighbours": {"chunk_entries": 2**53, "memory_limit_gib": PHYSICAL_GIB}},
    {"neighbours": {"chunk_entries": 300, "periodic": False}},
    {"kernel": {"name": "quadratic", "constants": "exact"}, "vorticity": {"corrected": True}},
    {"kernel": {"name": "cubic"}, "vorticity": {"volume": "neighbour"}},
]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    from dsph_post.synth.rundir import write_run
    from dsph_post.synth.scenes import SCENES

    root = tmp_path_factory.mktemp("fuzz_settings") / "sloshing"
    return write_run(SCENES["sloshing"](dp=0.02, parts=2, seed=1), root, formats=("bi4",))


@pytest.mark.slow
@pytest.mark.parametrize("sections", EDGE_VALUES, ids=[f"edge{k}" for k in range(len(EDGE_VALUES))])
def test_accepted_hostile_settings_run_every_stage(small_run: Path, sections):
    """Accepted values never end in a traceback or a warning: a result or a clear error."""
    import dsph_post as dp

    run = dp.open_run(small_run)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            res = dp.analyse(run, part=0, **sections)
        except (SettingsError, InputError) as exc:
            # a clear message, naming the setting (the tensile correction with the case's
            # Wendland kernel is refused only here, when the kernel is known)
            assert any(w in str(exc) for w in ("dsph_post", "memory", "tensile")), exc
            return
    assert res.arrays and res.stats
    for name, value in res.stats.items():
        if isinstance(value, float) and name != "disc_null_dof":  # inf: the normal limit
            assert not math.isinf(value), name


if __name__ == "__main__":  # the table of docs/reliability.md
    import tempfile

    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        results = fuzz(Path(tmp))
    took = time.perf_counter() - start
    table = Counter((m, o) for _, m, o, _ in results)
    print("| mutation | cases | accepted | SettingsError naming the file | failures |")
    print("|---|---:|---:|---:|---:|")
    for m in MUTATIONS:
        row = [table[(m, o)] for o in ("accepted", "refused", "FAILED")]
        print(f"| {m} | {sum(row):,} | {row[0]:,} | {row[1]:,} | {row[2]:,} |")
    row = [sum(table[(m, o)] for m in MUTATIONS) for o in ("accepted", "refused", "FAILED")]
    print(f"| **all** | **{sum(row):,}** | **{row[0]:,}** | **{row[1]:,}** | **{row[2]:,}** |")
    print(f"{len(results)} cases in {took:.1f} s")
    for k, m, o, d in results:
        if o == "FAILED":
            print(f"case {k} ({m}): {d}")
