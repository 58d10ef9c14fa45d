"""SPH kernels: normalisation, gradients, DualSPHysics's constants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from dsph_post.errors import SettingsError
from dsph_post.frame import CaseConstants
from dsph_post.sph.kernels import KERNELS, get_kernel, kernel_of_case, tensile_correction

H = 0.0282843


def integral(kernel, h):
    """Integral of W over the plane (2D) or space (3D), radially, by adaptive quadrature."""
    surface = 2 * math.pi if kernel.dim == 2 else 4 * math.pi
    power = kernel.dim - 1
    val, _ = integrate.quad(
        lambda r: surface * r**power * float(kernel.w(r, h)), 0, 2 * h, points=[h]
    )
    return val


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("dim", [2, 3])
def test_exact_kernels_integrate_to_one(name, dim):
    k = get_kernel(name, dim, "exact")
    for h in (H, 1.0, 3.7):
        assert integral(k, h) == pytest.approx(1.0, rel=1e-10)


@pytest.mark.parametrize("dim", [2, 3])
def test_dualsphysics_wendland_integrates_to_its_truncated_constant(dim):
    k = get_kernel("wendland", dim)
    exact = 7 / (4 * math.pi) if dim == 2 else 21 / (16 * math.pi)
    assert integral(k, H) == pytest.approx(k.a / exact, rel=1e-10)
    assert abs(k.a / exact - 1) > 1e-6  # truncated: not quite unity


def test_integral_on_a_cartesian_grid_2d():
    # an independent check of the 2D normalisation: a midpoint sum over a fine lattice
    k = get_kernel("wendland", 2, "exact")
    x = (np.arange(-400, 400) + 0.5) * (2 * H / 400)
    xx, zz = np.meshgrid(x, x)
    total = k.w(np.hypot(xx, zz), H).sum() * (2 * H / 400) ** 2
    assert total == pytest.approx(1.0, rel=1e-5)


def test_constants_are_dualsphysics_numbers():
    # METHOD.md and FunSphKernel.h (GetKernelWendland_Ctes, GetKernelCubic_Ctes)
    w2, w3 = get_kernel("wendland", 2), get_kernel("wendland", 3)
    assert (w2.a, w2.b) == (0.557, -2.7852)
    assert (w3.a, w3.b) == (0.41778, -2.08891)
    e2, e3 = get_kernel("wendland", 2, "exact"), get_kernel("wendland", 3, "exact")
    assert e2.a == pytest.approx(7 / (4 * math.pi)) and e2.b == pytest.approx(-5 * e2.a)
    assert e3.a == pytest.approx(21 / (16 * math.pi)) and e3.b == pytest.approx(-5 * e3.a)
    assert get_kernel("cubic", 2).a == pytest.approx(10 / (7 * math.pi))
    assert get_kernel("cubic", 3).a == pytest.approx(1 / math.pi)
    # Wendland value and fac as DualSPHysics computes them: awen/h^2, bwenh/h^4 in 2D
    q = 0.7
    assert w2.w(q * H, H) == pytest.approx(0.557 / H**2 * (1 - q / 2) ** 4 * (2 * q + 1))
    assert w2.grad_factor(q * H, H) == pytest.approx(-2.7852 / H**4 * (1 - q / 2) ** 3)
    assert w3.grad_factor(q * H, H) == pytest.approx(-2.08891 / H**5 * (1 - q / 2) ** 3)


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("constants", ["dualsphysics", "exact"])
def test_gradient_is_the_numerical_derivative(name, dim, constants):
    k = get_kernel(name, dim, constants)
    r = np.linspace(0.01, 1.99, 199) * H
    r = r[np.abs(r - H) > 1e-3 * H]  # the cubic's second derivative jumps at q = 1
    step = 1e-7 * H
    dwdr = (k.w(r + step, H) - k.w(r - step, H)) / (2 * step)
    if name == "wendland" and constants == "dualsphysics":
        # DualSPHysics's truncated b_D is not exactly -5 a_D: its gradient is the
        # derivative of W scaled by b_D / (-5 a_D) (1 + 5e-6 in 2D)
        dwdr = dwdr * k.b / (-5 * k.a)
        assert abs(k.b / (-5 * k.a) - 1) < 1e-4
    np.testing.assert_allclose(
        k.grad_factor(r, H) * r, dwdr, rtol=1e-6, atol=1e-9 * abs(dwdr).max()
    )


@pytest.mark.parametrize("name", KERNELS)
def test_zero_beyond_support_and_broadcasting(name):
    k = get_kernel(name, 2)
    assert k.w(2.0001 * H, H) == 0 and k.grad_factor(2.0001 * H, H) == 0
    r = np.array([[0.5], [1.0]]) * H
    h = np.array([H, 2 * H, 0.5 * H])
    w = k.w(r, h)
    assert w.shape == (2, 3)
    assert w[0, 1] == pytest.approx(float(k.w(0.5 * H, 2 * H)))
    assert np.all(np.isfinite(k.grad_factor(np.array([0.0, 1e-300]), H)))


def test_wendland_gradient_continuous_at_zero_and_cubic_limit():
    k = get_kernel("cubic", 2)
    # (1/r) dW/dr -> -3 a / h^4 at r = 0
    assert k.grad_factor(0.0, H) == pytest.approx(-3 * k.a / H**4)


def test_kernel_of_case_and_codes():
    case = CaseConstants(
        "c",
        h=H,
        dp=0.02,
        b=1.0,
        gamma=7.0,
        rho0=1000.0,
        massfluid=0.4,
        massbound=0.4,
        kernel=1,
        data2d=True,
    )
    k = kernel_of_case(case)
    assert (k.name, k.dim) == ("cubic", 2)
    assert get_kernel(2, 3).name == "wendland"
    with pytest.raises(SettingsError):
        get_kernel("gauss", 2)
    with pytest.raises(SettingsError):
        get_kernel("wendland", 1)
    with pytest.raises(SettingsError):
        get_kernel("wendland", 2, "rounded")
    with pytest.raises(SettingsError):
        get_kernel(7, 2)


def test_tensile_correction_as_dualsphysics_defines_it():
    k = get_kernel("cubic", 2)
    r = np.array([H / 1.5, 0.3 * H, 1.8 * H])
    pi, pj, rho = np.array([100.0, -50.0, 0.0]), np.array([20.0, 10.0, -5.0]), 1000.0
    got = tensile_correction(k, r, H, pi, rho, pj, rho)
    fab = (k.w(r, H) / k.w(H / 1.5, H)) ** 4
    ri = pi / rho**2 * np.where(pi > 0, 0.01, -0.2)
    rj = pj / rho**2 * np.where(pj > 0, 0.01, -0.2)
    np.testing.assert_allclose(got, fab * (ri + rj), rtol=1e-14)
    assert got[0] == pytest.approx(ri[0] + rj[0])  # fab = 1 at the reference spacing
    with pytest.raises(SettingsError):
        tensile_correction(get_kernel("wendland", 2), r, H, pi, rho, pj, rho)
