"""Windows out of a (deformed) region and their FFT cross-correlation: copies or mean-subtracted
masked windows, batched scipy / numpy FFTs or OpenCV's per-window DFT, and the windows' energies.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=True, inline="always")
def _copy_window(src, i0, j0, w, dst, k):
    """Copy one window out of the region."""
    for i in range(w):
        for j in range(w):
            dst[k, i, j] = src[i0 + i, j0 + j]


@njit(cache=True, fastmath=True)
def _extract_windows_all_good(da, db, r_start, c_start, w, wa, wb):
    """As _extract_windows for windows whose samples are all good: plain copies, which keep
    their means (the correlation removes them by zeroing the DC bin, _conj_mul)."""
    for k in range(r_start.shape[0]):
        _copy_window(da, r_start[k], c_start[k], w, wa, k)
        _copy_window(db, r_start[k], c_start[k], w, wb, k)


@njit(cache=True, fastmath=True)
def _bad_columns(good):
    """cnt[i, j]: bad samples (good == 0) in column j above row i; column-wise, so it vectorises
    (a window needs w differences instead of a summed-area table's sequential row sums)."""
    nr, nc = good.shape
    cnt = np.zeros((nr + 1, nc), dtype=np.int32)
    for i in range(nr):
        for j in range(nc):
            cnt[i + 1, j] = cnt[i, j] + (good[i, j] == 0.0)
    return cnt


@njit(cache=True, inline="always")
def _window_bad(cnt, i0, j0, w):
    """Bad samples in the w x w window starting at (i0, j0), from :func:`_bad_columns`."""
    n = 0
    for j in range(j0, j0 + w):
        n += cnt[i0 + w, j] - cnt[i0, j]
    return n


@njit(cache=True)
def _windows_clean(cnt, r_start, c_start, w, out):
    """out[k] = window k (start row/col in the region) has no bad sample, from :func:`_bad_columns`."""
    for k in range(r_start.shape[0]):
        out[k] = _window_bad(cnt, r_start[k], c_start[k], w) == 0


@njit(cache=True, fastmath=True, inline="always")
def _copy_masked(da, db, good, i0, j0, w, wa, wb, k):
    """Window k of a and b with the good samples' means subtracted and the others zeroed.
    Copies g * x while summing, then subtracts in the (cache-hot) window copy."""
    sa = 0.0
    sb = 0.0
    ng = 0.0
    for i in range(w):
        rsa = np.float32(0.0)  # float32 within a row (vectorises), float64 across rows
        rsb = np.float32(0.0)
        rn = np.float32(0.0)
        for j in range(w):
            g = good[i0 + i, j0 + j]
            x = g * da[i0 + i, j0 + j]
            y = g * db[i0 + i, j0 + j]
            wa[k, i, j] = x
            wb[k, i, j] = y
            rsa += x
            rsb += y
            rn += g
        sa += rsa
        sb += rsb
        ng += rn
    ma = np.float32(sa / ng) if ng > 0 else np.float32(0.0)
    mb = np.float32(sb / ng) if ng > 0 else np.float32(0.0)
    for i in range(w):
        for j in range(w):
            g = good[i0 + i, j0 + j]
            wa[k, i, j] -= g * ma
            wb[k, i, j] -= g * mb


@njit(cache=True, fastmath=True)
def _extract_windows(da, db, good, cnt, r_start, c_start, w, wa, wb):
    """Copy windows (start row/col in the region, px) out of the deformed region, subtract the
    mean of the good samples (``good`` = 1.0, else 0.0) and zero the others.
    ``cnt`` = ``_bad_columns(good)``."""
    for k in range(r_start.shape[0]):
        i0 = r_start[k]
        j0 = c_start[k]
        if _window_bad(cnt, i0, j0, w) == 0:
            # all good (most windows): a plain copy, the mean is removed in _conj_mul
            _copy_window(da, i0, j0, w, wa, k)
            _copy_window(db, i0, j0, w, wb, k)
        else:
            _copy_masked(da, db, good, i0, j0, w, wa, wb, k)


@njit(cache=True, fastmath=True)
def _conj_mul(fa, fb, w, energy):
    """fa <- conj(fa) * fb in place (one pass over the spectra instead of numpy's two), DC bins
    zeroed first: the correlation of the mean-subtracted windows, whatever their means.

    On the way, energy[k] = sqrt(Ea Eb), the windows' energies about their means (intensity^2),
    by Parseval from the half spectra (rfft along the last axis, of length w: the bins strictly
    between 0 and w/2 stand for two), so that extracting a window is a plain copy."""
    n, p, q = fa.shape
    g = np.full(q, np.float32(2.0))
    g[0] = 1.0
    if w % 2 == 0:
        g[q - 1] = 1.0
    norm = 1.0 / (w * w)
    for k in range(n):
        fa[k, 0, 0] = 0.0
        fb[k, 0, 0] = 0.0
        ea = 0.0
        eb = 0.0
        for i in range(p):
            ra = np.float32(0.0)  # float32 within a row (vectorises), float64 across rows
            rb = np.float32(0.0)
            for j in range(q):
                x = fa[k, i, j]
                y = fb[k, i, j]
                ra += g[j] * (x.real * x.real + x.imag * x.imag)
                rb += g[j] * (y.real * y.real + y.imag * y.imag)
                fa[k, i, j] = x.conjugate() * y
            ea += ra
            eb += rb
        energy[k] = np.sqrt(ea * eb) * norm


def _private_pocketfft():
    """scipy.fft's own pocketfft binding, or None. Its public wrappers check their arguments for ~40 us a call,
    10 ms of a 1024^2 pair's ~100 batches (the same transforms, bit for bit). The binding is private: it is
    used only if this scipy has it *and* its r2c / c2r give the public functions' result on a probe, so a
    changed layout or signature falls back to the public functions instead of failing a run."""
    try:
        import scipy.fft as sfft
        from scipy.fft._pocketfft import pypocketfft as pp

        probe = np.random.default_rng(0).random((2, 8, 8), dtype=np.float32)
        f = pp.r2c(probe, (1, 2), True, 0, None, 1)
        ok = np.array_equal(f, sfft.rfft2(probe, axes=(-2, -1), workers=1))
        ok &= np.allclose(pp.c2r(f, (1, 2), 8, False, 2, None, 1), probe, atol=1e-6)
        return pp if ok else None
    except Exception:  # noqa: BLE001 -- any failure of a private API means: use the public one
        return None


_pocketfft = _private_pocketfft()


def _fft_scipy(wa, wb, energy):
    import scipy.fft as sfft

    w = wa.shape[-1]
    if _pocketfft is not None and wa.dtype == np.float32 and wb.dtype == np.float32:
        axes = (wa.ndim - 2, wa.ndim - 1)
        fa = _pocketfft.r2c(wa, axes, True, 0, None, 1).reshape(-1, w, w // 2 + 1)
        fb = _pocketfft.r2c(wb, axes, True, 0, None, 1).reshape(-1, w, w // 2 + 1)
        _conj_mul(fa, fb, w, energy)
        return _pocketfft.c2r(fa, (1, 2), w, False, 2, None, 1)  # inverse, normalised by 1 / w^2
    fa = sfft.rfft2(wa, axes=(-2, -1), workers=1).reshape(-1, w, w // 2 + 1)
    fb = sfft.rfft2(wb, axes=(-2, -1), workers=1).reshape(-1, w, w // 2 + 1)
    _conj_mul(fa, fb, w, energy)
    return sfft.irfft2(fa, s=(w, w), axes=(1, 2), workers=1, overwrite_x=True)


def _fft_numpy(wa, wb, energy):
    w = wa.shape[-1]
    fa = np.fft.rfft2(wa.reshape(-1, w, w)).astype(np.complex64)
    fb = np.fft.rfft2(wb.reshape(-1, w, w)).astype(np.complex64)
    _conj_mul(fa, fb, w, energy)
    return np.fft.irfft2(fa, s=(w, w)).astype(np.float32)


def _fft_cv2(wa, wb, energy):
    """One cv2.dft / mulSpectrums / idft per window (OpenCV has no batched 2D DFT)."""
    import cv2

    w = wa.shape[-1]
    wa = wa.reshape(-1, w, w)
    wb = wb.reshape(-1, w, w)
    out = np.empty_like(wa)
    for k in range(wa.shape[0]):
        fa = cv2.dft(wa[k], flags=cv2.DFT_COMPLEX_OUTPUT)
        fb = cv2.dft(wb[k], flags=cv2.DFT_COMPLEX_OUTPUT)
        fa[0, 0] = fb[0, 0] = 0.0  # as _conj_mul: the windows' means removed
        energy[k] = np.sqrt(np.sum(fa.astype(np.float64) ** 2) * np.sum(fb.astype(np.float64) ** 2)) / (w * w)
        prod = cv2.mulSpectrums(fb, fa, 0, conjB=True)
        out[k] = cv2.idft(prod, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
    return out


# Windows per batch, so that a batch's windows, spectra and planes go from extraction to peak
# search in cache and no fresh 50 MB of buffers are paged in per pass. The FFT's working set
# grows as w^2 and its per-window work as w^2 log w against a fixed cost per call: measured on one
# core (2 MB L2), batches of 1024 / 64 / 16 windows of 16 / 32 / 64 px were within 5 % of the
# fastest, whole stacks 30-50 % slower, and 64 px windows fell off a cliff above 16 a batch.
def _batch_size(w):
    return max(16, (1 << 26) // w ** 4)


# "auto" = scipy: batched scipy.fft was the fastest for 16-64 px windows on one core
# (benchmarks/results/piv_tradeoff.md, FFT backends table).
_FFT = {"scipy": _fft_scipy, "numpy": _fft_numpy, "cv2": _fft_cv2}


def correlate_windows(wa, wb, *, fft: str = "auto", energy=None):
    """Circular cross-correlation planes of two stacks of windows (zero shift at index (0, 0)).

    Parameters
    ----------
    wa, wb : float32 arrays (..., w, w)
        Windows (image intensity units), any leading shape (a strided view of an image's
        windows is read in place by the scipy backend); their means are removed (the DC bin
        is zeroed).
    fft : {"auto", "scipy", "numpy", "cv2"}
        Implementation of the FFTs ("auto" = batched scipy.fft, the fastest measured).
    energy : float64 array (n,), optional
        Filled with sqrt(Ea Eb), the windows' energies about their means (intensity^2).

    Returns
    -------
    planes : float32 array (n, w, w), n the product of the leading dimensions;
    ``planes[k, i, j] = sum_x wa'[k, x] wb'[k, x + (i, j)]`` (circular), ``'`` the window minus
    its mean.
    """
    if wa.shape != wb.shape or wa.ndim < 3 or wa.shape[-1] != wa.shape[-2]:
        raise ValueError(f"wa and wb must be stacks (..., w, w) of one shape, got {wa.shape} and {wb.shape}.")
    name = "scipy" if fft == "auto" else fft
    if name not in _FFT:
        raise ValueError(f"fft={fft!r}: choose one of {tuple(_FFT) + ('auto',)}.")
    n = int(np.prod(wa.shape[:-2]))
    if energy is None:
        energy = np.empty(n)
    elif energy.shape != (n,):
        raise ValueError(f"energy must have shape ({n},), got {energy.shape}.")
    return _FFT[name](wa, wb, energy)
