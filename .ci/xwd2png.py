"""Convert an X window dump (``xwd -root``) to PNG, with numpy and VTK (pvpython's Python).

    pvpython .ci/xwd2png.py SCREEN.xwd SCREEN.png

Only what Xvfb's 24-bit screens dump: ZPixmap, 24 or 32 bits per pixel, true colour. Used by
.ci/paraview_check.sh to keep a screenshot of the ParaView GUI with the dsph-post plugin.
"""

import struct
import sys

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkIOImage import vtkPNGWriter


def read_xwd(path):
    """The dump as an (height, width, 3) uint8 RGB array."""
    with open(path, "rb") as fh:
        data = fh.read()
    header = struct.unpack(">25I", data[:100])
    (size, _version, fmt, _depth, width, height, _xoff, byte_order) = header[:8]
    bpp, bytes_per_line, _visual = header[11], header[12], header[13]
    masks = header[14:17]
    ncolors = header[19]
    if fmt != 2 or bpp not in (24, 32):
        sys.exit(f"xwd2png: {path}: format {fmt}, {bpp} bits per pixel (want ZPixmap, 24/32)")
    start = size + 12 * ncolors
    nbytes = bpp // 8
    rows = np.frombuffer(data, np.uint8, count=height * bytes_per_line, offset=start)
    px = rows.reshape(height, bytes_per_line)[:, : width * nbytes].reshape(height, width, nbytes)
    order = range(nbytes) if byte_order == 0 else range(nbytes - 1, -1, -1)
    pix = np.zeros((height, width), np.uint32)
    for k, byte in enumerate(order):
        pix |= px[..., byte].astype(np.uint32) << np.uint32(8 * k)
    out = np.empty((height, width, 3), np.uint8)
    for k, mask in enumerate(masks):
        shift = (mask & -mask).bit_length() - 1
        out[..., k] = (pix & mask) >> shift
    return out


def write_png(rgb, path):
    """Write an (height, width, 3) uint8 array as a PNG (VTK's rows go bottom-up)."""
    h, w, _ = rgb.shape
    image = vtkImageData()
    image.SetDimensions(w, h, 1)
    arr = numpy_to_vtk(np.ascontiguousarray(rgb[::-1]).reshape(-1, 3), deep=True)
    image.GetPointData().SetScalars(arr)
    writer = vtkPNGWriter()
    writer.SetFileName(path)
    writer.SetInputData(image)
    writer.Write()


if __name__ == "__main__":
    rgb = read_xwd(sys.argv[1])
    write_png(rgb, sys.argv[2])
    lit = float(np.mean(np.any(rgb != rgb[0, 0], axis=-1)))
    print(f"xwd2png: {sys.argv[2]}: {rgb.shape[1]}x{rgb.shape[0]}, {lit:.1%} not background")
