"""SPH kernels as DualSPHysics defines them (METHOD.md "Kernels as DualSPHysics writes them").

Every kernel has support ``2 h`` and is written with ``q = r / h`` as

    W(r, h) = a_D / h^D f(q),        0 <= q <= 2 (W = 0 beyond),

where ``D`` is the dimension (2 for the x-z plane of DualSPHysics 2D runs, 3) and ``a_D``
the normalisation that makes W integrate to 1 over its support. The gradient with respect
to the centre particle i is

    grad_i W(r_ij, h) = F(r_ij, h) r_ij,     F = (1 / r) dW/dr,   r_ij = pos_i - pos_j,

which :meth:`Kernel.grad_factor` returns (DualSPHysics's ``fac``); F < 0 inside the
support, so grad_i W points from i towards j.

Kernels
-------
``wendland`` (DualSPHysics ``Kernel = 2``), Wendland C2:
    f = (1 - q/2)^4 (2 q + 1),  F = b_D / h^(D+2) (1 - q/2)^3 with b_D = -5 a_D.
    DualSPHysics (``FunSphKernel.h``, ``GetKernelWendland_Ctes``) uses truncated decimals:
    2D a_D = 0.557, b_D = -2.7852; 3D a_D = 0.41778, b_D = -2.08891. The exact values are
    7 / (4 pi), 21 / (16 pi) and -5 a_D.
``cubic`` (DualSPHysics ``Kernel = 1``), the cubic spline (Monaghan and Lattanzio 1985):
    f = 1 - 1.5 q^2 + 0.75 q^3 for q <= 1, 0.25 (2 - q)^3 for 1 < q <= 2;
    a_D = 10 / (7 pi) in 2D, 1 / pi in 3D. DualSPHysics computes these in double precision
    from pi (``GetKernelCubic_Ctes``), so its constants are the exact ones (only rounded
    to float32 there); ``"dualsphysics"`` and ``"exact"`` coincide for this kernel.
``quadratic``, the quadratic kernel of Johnson, Stryk and Beissel (1996), the paper's:
    f = 3/16 q^2 - 3/4 q + 3/4;  a_D = 2 / pi in 2D, 5 / (4 pi) in 3D. Its gradient does not
    vanish at r = 0 (a cusp); :meth:`Kernel.grad_factor` returns 0 there (r_ij = 0, so the
    gradient of a coincident pair is taken as zero, as DualSPHysics skips such pairs).

Tensile correction (cubic spline only, Monaghan 2000, as DualSPHysics's
``GetKernelCubic_Tensil``): the term

    R_ij = (W(r, h) / W(dp, h))^4 (R_i + R_j),   R_k = p_k / rho_k^2 * (0.01 if p_k > 0 else -0.2)

is added to ``(p_i + p_j) / (rho_i rho_j)`` in the momentum equation, with DualSPHysics's
fixed ``dp = h / 1.5`` (``deltap = 1/1.5`` in q, whatever the case's h/dp);
:func:`tensile_correction`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import SettingsError
from ..frame import KERNEL_NAMES, CaseConstants

__all__ = [
    "Kernel",
    "get_kernel",
    "kernel_of_case",
    "tensile_correction",
    "KERNELS",
    "CONSTANTS",
    "SUPPORT_FACTOR",
]

#: Support radius in units of h, for every kernel.
SUPPORT_FACTOR = 2.0

#: Names of the kernels :func:`get_kernel` knows.
KERNELS = ("wendland", "cubic", "quadratic")

#: The choices of normalisation constants.
CONSTANTS = ("dualsphysics", "exact")

#: (name, dim, constants) -> (a_D, b_D); b_D is only used by the Wendland kernel.
_NORMALISATION = {
    ("wendland", 2, "dualsphysics"): (0.557, -2.7852),
    ("wendland", 3, "dualsphysics"): (0.41778, -2.08891),
    ("wendland", 2, "exact"): (7.0 / (4.0 * math.pi), -35.0 / (4.0 * math.pi)),
    ("wendland", 3, "exact"): (21.0 / (16.0 * math.pi), -105.0 / (16.0 * math.pi)),
    ("cubic", 2, "dualsphysics"): (10.0 / (7.0 * math.pi), float("nan")),
    ("cubic", 3, "dualsphysics"): (1.0 / math.pi, float("nan")),
    ("cubic", 2, "exact"): (10.0 / (7.0 * math.pi), float("nan")),
    ("cubic", 3, "exact"): (1.0 / math.pi, float("nan")),
    ("quadratic", 2, "dualsphysics"): (2.0 / math.pi, float("nan")),
    ("quadratic", 3, "dualsphysics"): (5.0 / (4.0 * math.pi), float("nan")),
    ("quadratic", 2, "exact"): (2.0 / math.pi, float("nan")),
    ("quadratic", 3, "exact"): (5.0 / (4.0 * math.pi), float("nan")),
}

#: DualSPHysics's q of the reference spacing in the cubic tensile correction.
_TENSILE_Q = 1.0 / 1.5


@dataclass(frozen=True)
class Kernel:
    """One SPH kernel in one dimension with one set of constants (module docstring).

    Attributes
    ----------
    name : {"wendland", "cubic", "quadratic"}
    dim : {2, 3}
    constants : {"dualsphysics", "exact"}
    a : float
        Normalisation ``a_D`` of ``W = a_D / h^D f(q)``.
    b : float
        Wendland gradient constant ``b_D`` (``F = b_D / h^(D+2) (1 - q/2)^3``); NaN else.
    """

    name: str
    dim: int
    constants: str
    a: float
    b: float

    @property
    def support_factor(self) -> float:
        """Support radius in units of h (2 for every kernel)."""
        return SUPPORT_FACTOR

    def _q(self, r, h):
        r = np.asarray(r, dtype=np.float64)
        h = np.asarray(h, dtype=np.float64)
        return r / h, h

    def shape(self, q: np.ndarray) -> np.ndarray:
        """The dimensionless profile ``f(q)`` (0 beyond q = 2)."""
        q = np.asarray(q, dtype=np.float64)
        inside = q <= SUPPORT_FACTOR
        if self.name == "wendland":
            t = 1.0 - 0.5 * q
            t2 = t * t
            f = (2.0 * q + 1.0) * t2 * t2
        elif self.name == "cubic":
            near = 1.0 + (0.75 * q - 1.5) * q * q
            t = 2.0 - q
            f = np.where(q <= 1.0, near, 0.25 * t * t * t)
        else:
            f = (3.0 / 16.0) * q * q - 0.75 * q + 0.75
        return np.where(inside, f, 0.0)

    def w(self, r, h) -> np.ndarray:
        """Kernel value ``W(r, h) = a_D / h^D f(r / h)``; r and h broadcast together."""
        q, h = self._q(r, h)
        return self.a / h**self.dim * self.shape(q)

    def grad_scale(self, h) -> np.ndarray:
        """The factor of h in :meth:`grad_factor`: ``b_D / h^(D+2)`` (Wendland) or ``1 / h^(D+2)``.

        Evaluated in numpy, once a row, by the compiled sums too
        (:mod:`dsph_post.sph._numba_sums`, which take the rest of ``F`` from q alone):
        numpy's ``h ** 4`` is ``pow``, numba's multiplies and rounds differently (for half of
        100,001 values of h near 1.3e-3).
        """
        scale = 1.0 / np.asarray(h, dtype=np.float64) ** (self.dim + 2)
        return self.b * scale if self.name == "wendland" else scale

    def grad_factor(self, r, h) -> np.ndarray:
        """``F(r, h) = (1/r) dW/dr``, so that ``grad_i W_ij = F r_ij`` (r_ij = pos_i - pos_j).

        r and h broadcast together; 0 beyond the support. Finite at r = 0 for the Wendland
        and cubic kernels (their limit), 0 there for the quadratic one (module docstring).
        """
        q, h = self._q(r, h)
        scale = self.grad_scale(h)
        if self.name == "wendland":
            # (1 - q/2) clipped at 0 is the support test; in place, this is the hot path
            t = np.asarray(q * -0.5)
            t += 1.0
            np.maximum(t, 0.0, out=t)
            g = t * t
            g *= t
            g *= scale
            return g
        inside = q <= SUPPORT_FACTOR
        if self.name == "cubic":
            t = 2.0 - q
            with np.errstate(divide="ignore", invalid="ignore"):
                far = -0.75 * t * t / q
            g = self.a * np.where(q <= 1.0, 2.25 * q - 3.0, far)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                g = self.a * (0.375 - 0.75 / q)
            g = np.where(q > 0, g, 0.0)
        return np.where(inside, g * scale, 0.0)


def get_kernel(name: str, dim: int, constants: str = "dualsphysics") -> Kernel:
    """The kernel ``name`` in ``dim`` dimensions.

    Parameters
    ----------
    name : {"wendland", "cubic", "quadratic"}
        Also accepted: the case XML's codes 1 (cubic) and 2 (Wendland).
    dim : {2, 3}
        2 for DualSPHysics 2D runs (x-z plane).
    constants : {"dualsphysics", "exact"}
        DualSPHysics's truncated Wendland constants (default) or the exact ones.

    Raises
    ------
    SettingsError
        An unknown kernel, dimension or choice of constants.
    """
    if isinstance(name, (int, np.integer)) and not isinstance(name, bool):
        if int(name) not in KERNEL_NAMES:
            raise SettingsError(f"unknown kernel code {name} (1 cubic spline, 2 Wendland)")
        name = KERNEL_NAMES[int(name)]
    name = str(name).lower()
    if name not in KERNELS:
        raise SettingsError(f"unknown kernel {name!r}; choose one of {', '.join(KERNELS)}")
    if dim not in (2, 3):
        raise SettingsError(f"kernel dimension must be 2 or 3, got {dim!r}")
    if constants not in CONSTANTS:
        raise SettingsError(
            f"unknown kernel constants {constants!r}; choose one of {', '.join(CONSTANTS)}"
        )
    a, b = _NORMALISATION[(name, dim, constants)]
    return Kernel(name, dim, constants, a, b)


def kernel_of_case(case: CaseConstants, constants: str = "dualsphysics") -> Kernel:
    """The kernel the run used (``case.kernel``: 1 cubic, 2 Wendland) in the run's dimension."""
    return get_kernel(case.kernel_name, case.dim, constants)


def tensile_correction(kernel: Kernel, r, h, press_i, rho_i, press_j, rho_j) -> np.ndarray:
    """DualSPHysics's tensile correction of the cubic spline (module docstring).

    Returns ``(W(r, h) / W(h / 1.5, h))^4 (R_i + R_j)`` with
    ``R_k = p_k / rho_k^2 * (0.01 if p_k > 0 else -0.2)``, the term DualSPHysics adds to
    ``(p_i + p_j) / (rho_i rho_j)``; all arguments broadcast together.

    Raises
    ------
    SettingsError
        For any kernel but the cubic spline (DualSPHysics applies it to that one only).
    """
    if kernel.name != "cubic":
        raise SettingsError(
            f"the tensile correction is defined for the cubic spline only, not {kernel.name}"
        )
    q = np.asarray(r, dtype=np.float64) / np.asarray(h, dtype=np.float64)
    fab = kernel.shape(q) / kernel.shape(np.float64(_TENSILE_Q))
    fab = fab * fab
    fab = fab * fab
    press_i, press_j = np.asarray(press_i, float), np.asarray(press_j, float)
    rho_i, rho_j = np.asarray(rho_i, float), np.asarray(rho_j, float)
    ri = press_i / (rho_i * rho_i) * np.where(press_i > 0, 0.01, -0.2)
    rj = press_j / (rho_j * rho_j) * np.where(press_j > 0, 0.01, -0.2)
    return fab * (ri + rj)
