"""Reading a 100k-particle PartVTK BINARY file: dsph_post's reader vs vtkPolyDataReader.

Builds the file with :func:`dsph_post.io.partvtk.write_partvtk` from random but plausible
data (a 2D dam-break-like block: Idp, Vel, Rhop, Type, as PartVTK writes for fluid), then
times both readers on the same file in the same run: ``vtkPolyDataReader`` includes getting
numpy arrays out with ``vtk.util.numpy_support.vtk_to_numpy``. Prints medians and the ratio.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from dsph_post.frame import RawPart, build_frame
from dsph_post.io import partvtk

N = 100_000
REPEATS = 15


def make_frame(n: int = N, seed: int = 0):
    rng = np.random.default_rng(seed)
    dp = 0.002
    side = int(np.ceil(np.sqrt(n)))
    ix, iz = np.divmod(np.arange(n), side)
    pos = np.column_stack([ix * dp, np.zeros(n), iz * dp]) + rng.normal(0, dp / 20, (n, 3))
    pos[:, 1] = 0.0
    vel = rng.normal(0, 0.3, (n, 3))
    vel[:, 1] = 0.0
    rho = 1000.0 + rng.normal(0, 3, n)
    raw = RawPart(
        Path("bench"),
        {
            "idp": rng.permutation(n).astype(np.uint32),
            "pos": pos,
            "vel": vel,
            "rho": rho,
            "type": np.full(n, 3, np.uint8),
            "mass": np.full(n, 1000 * dp * dp),
            "press": 1.0e5 / 7 * ((rho / 1000.0) ** 7 - 1),
        },
        time=0.5,
    )
    return build_frame(raw)


def read_ours(path: Path) -> dict:
    return partvtk.read(path).arrays


def read_vtk(path: Path) -> dict:
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkPolyDataReader()
    reader.SetFileName(str(path))
    reader.ReadAllScalarsOn()
    reader.ReadAllFieldsOn()
    reader.Update()
    poly = reader.GetOutput()
    out = {"pos": vtk_to_numpy(poly.GetPoints().GetData())}
    pd = poly.GetPointData()
    for i in range(pd.GetNumberOfArrays()):
        out[pd.GetArray(i).GetName()] = vtk_to_numpy(pd.GetArray(i))
    return out


def timed(fn, path: Path, repeats: int) -> list[float]:
    fn(path)  # warm up (imports, page cache)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(path)
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    frame = make_frame()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "PartFluid_0000.vtk"
        start = time.perf_counter()
        partvtk.write_partvtk(path, frame, arrays=["Idp", "Vel", "Rhop", "Type"])
        t_write = time.perf_counter() - start
        ours_arrays, vtk_arrays = read_ours(path), read_vtk(path)
        assert np.array_equal(ours_arrays["pos"], vtk_arrays["pos"])
        assert np.array_equal(ours_arrays["idp"], vtk_arrays["Idp"])
        assert np.array_equal(ours_arrays["vel"], vtk_arrays["Vel"])
        ours = timed(read_ours, path, REPEATS)
        ref = timed(read_vtk, path, REPEATS)
        size = path.stat().st_size
    m_ours, m_ref = statistics.median(ours), statistics.median(ref)
    print(f"file: {N} particles, {size / 1e6:.2f} MB (Idp, Vel, Rhop, Type); write {t_write:.3f} s")
    for label, med, best in (
        ("dsph_post.io.partvtk.read", m_ours, min(ours)),
        ("vtkPolyDataReader + numpy", m_ref, min(ref)),
    ):
        print(f"{label:30s} median {med * 1e3:8.2f} ms  (min {best * 1e3:.2f} ms)")
    print(f"ratio vtk / ours: {m_ref / m_ours:.1f}x  ({REPEATS} repetitions each)")


if __name__ == "__main__":
    main()
