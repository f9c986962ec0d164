"""Analytic steady fields written as FlowFields: ground truth for compare.* tests and benchmarks.

Each field is ``u(x, t) = v(t) A(x - x0(t))`` (plus optional noise and holes) on a lab grid, with
an intruder of radius R falling along x = 0 at a decelerating speed ``v(t)``.  The known
decomposition parameters of each ``A`` are given beside it (derived in the docstrings, with
docs/design.md's convention: theta counterclockwise from the downward z axis as viewed,
r_hat = (sin, cos), theta_hat = (cos, -sin) in (x, z)).
"""

from __future__ import annotations

import numpy as np

from compare.field import Flag, Grid, make_flowfield

R_DEFAULT = 0.03  # m
DX_DEFAULT = 0.003  # m  (R / 10)


def polar(x, z):
    r = np.hypot(x, z)
    theta = np.arctan2(x, z)  # 0 straight down, counterclockwise as viewed (toward +x)
    return r, theta


def from_polar(A_r, A_t, theta):
    """Cartesian (A_x, A_z) from polar components."""
    s, c = np.sin(theta), np.cos(theta)
    return s * A_r + c * A_t, c * A_r - s * A_t


def no_motion(x, z, R):
    """A = 0: a_r = b_r = a_theta = b_theta = 1 at every radius."""
    return np.zeros_like(x), np.zeros_like(z)


def co_motion(x, z, R):
    """A = z_hat (grains move rigidly with the intruder): a_r = a_theta = 0, b undefined."""
    return np.zeros_like(x), np.ones_like(z)


def potential(x, z, R):
    """Potential flow past a cylinder moving down at v, in the lab frame.

    In the intruder frame the flow is uniform ``-v z_hat`` at infinity; adding ``v z_hat`` back,
    ``A = (R^2 / r^2) (cos(theta) r_hat + sin(theta) theta_hat)``, i.e. ``A_x = 2 R^2 x z / r^4``,
    ``A_z = R^2 (z^2 - x^2) / r^4``.  Then ``cos(theta) - A_r = (1 - R^2/r^2) cos(theta)`` and
    ``A_theta + sin(theta) = (1 + R^2/r^2) sin(theta)``: ``a_r = 1 - R^2/r^2``,
    ``a_theta = 1 + R^2/r^2``, ``b_r = b_theta = 1``.  Irrotational and divergence-free, its
    shear rate (a 2D dipole, |dW/dzeta| of the complex velocity) is ``2 R^2 / r^3``.
    """
    r2 = np.maximum(x**2 + z**2, 1e-30)  # the centre is masked anyway
    return 2 * R**2 * x * z / r2**2, R**2 * (z**2 - x**2) / r2**2


def potential_params(r_over_R):
    q = np.asarray(r_over_R, float)
    return {"a_r": 1 - q**-2, "b_r": np.ones_like(q), "a_theta": 1 + q**-2, "b_theta": np.ones_like(q)}


def potential_shear(x, z, R):
    return 2 * R**2 / np.maximum(np.hypot(x, z), 1e-12) ** 3


class StreamField:
    """Divergence-free ``A`` from the stream function ``psi = r sin(theta) - r a(r) sin(b(r) theta) / b(r)``.

    ``A_r = (1/r) dpsi/dtheta = cos(theta) - a cos(b theta)`` exactly, so ``a_r = a(r)``,
    ``b_r = b(r)`` with ``a = 1 - exp(-(r - R)/xi_a)`` and ``b = 1 + beta exp(-(r - R)/xi_b)``:
    ``1 - a_r`` decays with length ``xi_a`` and ``b_r - 1`` with ``xi_b``.
    ``A_theta = -dpsi/dr`` (computed exactly below).  With ``xi_b = inf`` (constant b) also
    ``a_theta = (a + r a') / b`` and ``b_theta = b`` exactly.  Divergence is zero by construction.
    """

    def __init__(self, R, *, xi_a=0.5, xi_b=1.85, beta=0.3):
        self.R, self.xa, self.xb, self.beta = R, xi_a * R, (np.inf if xi_b is None else xi_b * R), beta

    def a(self, r):
        return 1 - np.exp(-(r - self.R) / self.xa)

    def da(self, r):
        return np.exp(-(r - self.R) / self.xa) / self.xa

    def b(self, r):
        return 1 + self.beta * np.exp(-(r - self.R) / self.xb)

    def db(self, r):
        return -self.beta * np.exp(-(r - self.R) / self.xb) / self.xb

    def params(self, r_over_R):
        r = np.asarray(r_over_R, float) * self.R
        out = {"a_r": self.a(r), "b_r": self.b(r)}
        if not np.isfinite(self.xb):
            out["a_theta"] = (self.a(r) + r * self.da(r)) / self.b(r)
            out["b_theta"] = self.b(r)
        return out

    def __call__(self, x, z, R=None):
        r, th = polar(x, z)
        r = np.maximum(r, 1e-12)
        a, da, b, db = self.a(r), self.da(r), self.b(r), self.db(r)
        A_r = np.cos(th) - a * np.cos(b * th)
        # d/dr [r a sin(b th) / b]
        g = (a + r * da) * np.sin(b * th) / b + r * a * (th * np.cos(b * th) * db / b - np.sin(b * th) * db / b**2)
        A_t = -np.sin(th) + g
        return from_polar(A_r, A_t, th)


def simple_shear(G):
    """``A_x = G z`` about the centre: shear rate (d1 - d2)/2 = |G| / 2 (1/m), zero divergence."""
    def f(x, z, R):
        return G * z, np.zeros_like(z)
    return f


def _correlated_noise(rng, shape, length):
    """Unit-variance noise on ``shape``, white smoothed by a Gaussian of ``length`` nodes (0: white)."""
    w = rng.standard_normal(shape)
    if not length > 0:
        return w
    from scipy.ndimage import gaussian_filter

    delta = np.zeros((int(8 * length) + 1,) * 2)
    delta[delta.shape[0] // 2, delta.shape[1] // 2] = 1.0
    gain = np.sqrt(np.sum(gaussian_filter(delta, length, mode="constant") ** 2))
    return gaussian_filter(w, length, mode="reflect") / gain


def make_field(A, *, R=R_DEFAULT, dx=DX_DEFAULT, nt=40, v0=4.0, tau=0.05, fps=2000.0, z_start=0.045,
               noise=0.0, holes=0.0, seed=0, source="piv", x_offset=0.0, grid=None, v_scale=None,
               free_surface=True, noise_length=0.0, noise_rho=0.0):
    """A FlowField ``u = v(t) A(x - x0(t)) (+ noise v)`` with a decelerating intruder.

    Parameters
    ----------
    A : callable (x_rel, z_rel, R) -> (A_x, A_z)
    R, dx : float
        Intruder radius and node spacing (m).
    nt : int
        Frames, at ``fps`` (Hz).
    v0, tau : float
        ``v(t) = v0 exp(-t / tau)`` (m/s, s) unless ``v_scale`` (array of nt speeds, m/s) is given.
    noise : float
        Standard deviation of added white noise in units of v (i.e. on A).
    holes : float
        Fraction of nodes randomly flagged outside in each frame.
    noise_length : float
        Correlation length of the noise in nodes: white noise smoothed by a Gaussian of this standard
        deviation (0: white), rescaled to keep the standard deviation ``noise``, as PIV windows and
        coarse-graining kernels correlate neighbouring nodes.
    noise_rho : float
        Frame-to-frame correlation coefficient of the noise (AR(1), in [0, 1)): 0 independent frames.
    """
    if not 0 <= noise_rho < 1:
        raise ValueError(f"noise_rho={noise_rho!r}: give the frame-to-frame correlation in [0, 1).")
    rng = np.random.default_rng(seed)
    t = np.arange(nt) / fps
    v = v0 * np.exp(-t / tau) if v_scale is None else np.asarray(v_scale, float)
    zc = z_start + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fps)])
    xc = np.full(nt, x_offset)
    if grid is None:
        grid = Grid.covering(x_min=-4 * R, x_max=4 * R, z_min=-0.5 * R, z_max=zc.max() + 5 * R, dx=dx)
    X, Z = np.meshgrid(grid.x, grid.z)
    u_x = np.empty((nt,) + grid.shape)
    u_z = np.empty_like(u_x)
    flag = np.full(u_x.shape, Flag.OK, np.int8)
    e = None
    for k in range(nt):
        ax, az = A(X - xc[k], Z - zc[k], R)
        if noise:
            w = np.stack([_correlated_noise(rng, grid.shape, noise_length) for _ in range(2)])
            e = w if e is None else noise_rho * e + np.sqrt(1 - noise_rho**2) * w
            ax = ax + noise * e[0]
            az = az + noise * e[1]
        u_x[k] = v[k] * ax
        u_z[k] = v[k] * az
        inside = (X - xc[k]) ** 2 + (Z - zc[k]) ** 2 < R**2
        if free_surface:
            flag[k][Z < 0] = Flag.OUTSIDE
        if holes:
            flag[k][rng.random(grid.shape) < holes] = Flag.OUTSIDE
        flag[k][inside] = Flag.MASKED
    return make_flowfield(grid, t, u_x, u_z, source=source, flag=flag, intruder_x=xc, intruder_z=zc,
                          intruder_v=v, intruder_radius=R, fps=fps)
