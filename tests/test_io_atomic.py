"""The tool's CSV writer gives pandas' text (``to_csv(index=False, float_format="%.9g")``)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dsph_post.io.atomic import csv_text, write_csv_atomic


def hostile_table(n: int, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    f = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    f[::7], f[::11], f[::13], f[::17], f[::19] = np.nan, np.inf, -np.inf, -0.0, 5e-324
    f[::23] = np.round(f[::23])
    with np.errstate(over="ignore"):
        f32 = f.astype(np.float32)  # beyond float32: inf
    return pd.DataFrame(
        {
            "Idp": rng.integers(-(2**62), 2**62, n),
            "u8": rng.integers(0, 255, n).astype(np.uint8),
            "i8": rng.integers(-128, 127, n).astype(np.int8),
            "flag": rng.random(n) < 0.5,
            "x": f,
            "x32": f32,
            "region": rng.choice(["lower", "upper", "all", "tail end"], n),
        }
    )


@pytest.mark.parametrize("seed", range(3))
def test_the_same_text_as_pandas(seed):
    table = hostile_table(3000, seed)
    for t in (table, table.iloc[:0], table.iloc[:1], table[["x", "Idp"]]):
        assert csv_text(t) == t.to_csv(index=False, float_format="%.9g")


@pytest.mark.parametrize(
    "table",
    [
        pd.DataFrame({"x": [1.0, np.nan]}),  # one column: the csv module quotes an empty field
        pd.DataFrame({"s": ["a,b", "c"], "x": [1.0, 2.0]}),  # a string that needs quoting
        pd.DataFrame({"s": ["", "c"], "x": [1.0, 2.0]}),
        pd.DataFrame({"n": pd.array([1.0, None], dtype="Float64"), "x": [1.0, 2.0]}),  # nullable
        pd.DataFrame({"o": [1, "a"], "x": [1.0, 2.0]}),  # mixed
        pd.DataFrame([[1, 2.0, 3]], columns=["a", "x", "a"]),  # a name twice
    ],
)
def test_what_it_cannot_format_is_left_to_pandas(table):
    assert csv_text(table) == table.to_csv(index=False, float_format="%.9g")


def test_written_atomically_and_read_back(tmp_path):
    table = hostile_table(500, 7)
    path = tmp_path / "t.csv"
    write_csv_atomic(path, table)
    back = pd.read_csv(path)
    np.testing.assert_array_equal(back["Idp"], table["Idp"])
    np.testing.assert_array_equal(back["x32"].isna(), table["x32"].isna())
    assert list(tmp_path.iterdir()) == [path]


def test_few_distinct_values_give_the_same_text_as_pandas():
    """The lookups of repeated values (counts, breaks, zeros) against pandas' own text,
    with NaN, infinities, both zeros, float32 and unsigned, large and small spans."""
    rng = np.random.default_rng(5)
    n = 5000
    rep = rng.choice([0.0, 1.5, np.nan, 1e-7, 3.0, np.inf, -np.inf, 2.0 / 3.0], n)
    table = pd.DataFrame(
        {
            "count": rng.integers(0, 21, n),
            "neg": rng.integers(-3, 4, n).astype(np.int8),
            "big": rng.integers(2**62, 2**62 + 40, n),
            "u64": rng.integers(0, 30, n).astype(np.uint64),
            "wide": rng.integers(0, 10**9, n),
            "rep": rep,
            "rep32": rep.astype(np.float32),
            "zeros": np.where(rng.random(n) < 0.5, 0.0, -0.0),
            "breaks": np.where(rng.random(n) < 0.7, np.nan, rng.integers(1, 30, n)),
        }
    )
    assert csv_text(table) == table.to_csv(index=False, float_format="%.9g")


def test_nullable_integers_give_the_same_text_as_pandas(monkeypatch):
    """pandas' Int64/UInt64/Int8 (the flagged table's breaks), missing values empty, all
    missing, none missing, a span too wide for the lookup, the extremes of each type."""
    rng = np.random.default_rng(9)
    n = 4000
    missing = rng.random(n) < 0.4

    def masked(values, dtype):
        arr = pd.array(values, dtype=dtype)
        arr[missing] = pd.NA
        return arr

    table = pd.DataFrame(
        {
            "breaks": masked(rng.integers(1, 30, n), "Int64"),
            "wide": masked(rng.integers(-(2**62), 2**62, n), "Int64"),
            "u64": masked(rng.integers(2**63, 2**64 - 1, n, dtype=np.uint64), "UInt64"),
            "i8": masked(rng.integers(-128, 128, n), "Int8"),
            "none_missing": pd.array(rng.integers(0, 5, n), dtype="Int64"),
            "all_missing": pd.array([pd.NA] * n, dtype="Int64"),
            "x": rng.random(n),
        }
    )
    expected = [t.to_csv(index=False, float_format="%.9g") for t in (table, table.iloc[:3])]

    def no_pandas(*args, **kwargs):
        raise AssertionError("left to pandas' writer")

    monkeypatch.setattr(pd.DataFrame, "to_csv", no_pandas)  # formatted here, not by pandas
    assert [csv_text(table), csv_text(table.iloc[:3])] == expected


def test_edge_values_give_the_same_text_as_pandas(monkeypatch):
    """Integer extremes, non-ASCII and pandas string columns, booleans, no rows."""
    table = pd.DataFrame(
        {
            "i64": np.array([np.iinfo(np.int64).min, -1, 0, np.iinfo(np.int64).max]),
            "u64": np.array([0, 1, 2**63, np.iinfo(np.uint64).max], dtype=np.uint64),
            "i16": np.array([-32768, 0, 7, 32767], dtype=np.int16),
            "flag": [True, False, False, True],
            "name": ["dépôt", "水", "a b", "x"],
            "label": pd.array(["lower", "upper", "lower", "all"], dtype="string"),
            "x": [np.nan, -0.0, 1e300, -np.inf],
        }
    )
    expected = [t.to_csv(index=False, float_format="%.9g") for t in (table, table.iloc[:0])]

    def no_pandas(*args, **kwargs):
        raise AssertionError("left to pandas' writer")

    monkeypatch.setattr(pd.DataFrame, "to_csv", no_pandas)
    assert [csv_text(table), csv_text(table.iloc[:0])] == expected


def test_a_missing_string_is_left_to_pandas():
    table = pd.DataFrame({"s": pd.array(["a", None], dtype="string"), "x": [1.0, 2.0]})
    assert csv_text(table) == table.to_csv(index=False, float_format="%.9g")
