"""A long run's manifest: the one save of a batch's end, at 100, 1,000 and 2,000 parts.

A batch writes ``manifest.json`` when it starts and when it ends (each part's record goes
to a file of its own when the part is done: ``dsph_post.batch.records``). Here a real
record (a part of the sloshing scene at dp 0.02, every stage, from a batch in a temporary
folder) is copied into manifests of 100, 1,000 and 2,000 parts, and a save is timed
(``save_manifest``), with one part's record file for comparison; medians of ``REPEATS``.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from dsph_post.batch import PartRecord, run_pipeline
from dsph_post.batch.records import RecordLog, save_manifest
from dsph_post.synth.rundir import write_run
from dsph_post.synth.scenes import scene_sloshing

REPEATS = 5


def _median_seconds(fn) -> float:
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run = write_run(scene_sloshing(dp=0.02, parts=2, seed=0), tmp / "run", formats=("bi4",))
        run_pipeline(run, tmp / "out")
        manifest = json.loads((tmp / "out" / "manifest.json").read_text())
        first = manifest["parts"][0]
        record = PartRecord.from_dict(first)
        print(f"a record: {len(json.dumps(first))} bytes of JSON")
        log = RecordLog(tmp / "saves")
        one = _median_seconds(lambda: log.write(record))
        print(f"one part's record file: {one * 1e3:6.2f} ms")
        for n in (100, 1000, 2000):
            manifest["parts"] = [PartRecord.from_dict(dict(first, part=k)) for k in range(n)]
            save = _median_seconds(lambda m=manifest: save_manifest(tmp, m))
            print(f"{n:5d} parts: the manifest's save {save * 1e3:6.1f} ms")


if __name__ == "__main__":
    main()
