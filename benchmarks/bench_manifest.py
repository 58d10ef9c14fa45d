"""A long run's manifest saves: each save encodes only what is new (``manifest_text``).

A batch saves ``manifest.json`` after its parts (``pipeline.MANIFEST_PACE`` and
``MANIFEST_MIN_INTERVAL`` space the saves), one JSON line a part's record. Here a real
record (a part of the sloshing scene at dp 0.02, every stage, from a batch in a temporary
folder) is copied into manifests of 100, 1,000 and 2,000 parts, and one save after a new
part is timed (``manifest_text`` with the batch's cache from the save before, then
``write_text_atomic``) against the same save encoding every record (no cache), medians of
``REPEATS``.
"""

from __future__ import annotations

import copy
import json
import statistics
import tempfile
import time
from pathlib import Path

from dsph_post.io.atomic import write_text_atomic
from dsph_post.pipeline import manifest_text, run_pipeline
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing

REPEATS = 5


def _save_seconds(manifest: dict, records: list, cache: dict | None, path: Path) -> float:
    times = []
    for _ in range(REPEATS):
        manifest["parts"] = records[:-1]
        if cache is not None:
            manifest_text(manifest, cache)  # the save before this part
        manifest["parts"] = records
        start = time.perf_counter()
        write_text_atomic(path, manifest_text(manifest, cache))
        times.append(time.perf_counter() - start)
        records[-1] = copy.deepcopy(records[-1])  # the new part: a record not seen before
    return statistics.median(times)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run = write_run(scene_sloshing(dp=0.02, parts=2, seed=0), tmp / "run", formats=("bi4",))
        run_pipeline(run, tmp / "out")
        manifest = json.loads((tmp / "out" / "manifest.json").read_text())
        record = manifest["parts"][0]
        print(f"a record: {len(json.dumps(record))} bytes of JSON")
        for n in (100, 1000, 2000):
            records = [dict(copy.deepcopy(record), part=k) for k in range(n)]
            cached = _save_seconds(manifest, records, {}, tmp / "manifest.json")
            whole = _save_seconds(manifest, records, None, tmp / "manifest.json")
            print(
                f"{n:5d} parts: a save {cached * 1e3:6.1f} ms, encoding every record "
                f"{whole * 1e3:6.1f} ms ({whole / cached:.1f} x)"
            )


if __name__ == "__main__":
    main()
