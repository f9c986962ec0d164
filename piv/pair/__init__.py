"""The PIV pair engine: multipass FFT cross-correlation of one image pair with window offset and
symmetric deformation (:func:`correlate_pair`, in ``multipass``), by concern: ``lattice`` (where the
windows sit, pass by pass), ``screening`` (which are correlated), ``predictor``, ``interpolation``
and ``deformation`` (the resampled windows), ``fft`` (their correlation), ``peak`` (sub-pixel peak),
``windows`` (one set of windows end to end) and ``validation``.

Pixel convention (docs/design.md): pixel (row i, column j) has its centre at (i, j); a window of
``w`` px centred at ``c`` (fractional allowed) covers the samples ``c + k - (w - 1)/2``,
``k = 0 .. w-1``. Displacements are in px per frame pair, ``drow`` downward.

Each pass k correlates windows ``windows[k]`` on a lattice of step ``windows[k] (1 - overlap)``
covering the requested nodes; the last pass uses the caller's nodes. From the second
correlation on, both images are resampled at ``q -/+ u(q)/2`` (central difference, Wereley &
Meinhart 2001), ``u`` the previous pass's validated field interpolated by its bicubic spline, so
the measured displacement belongs to the window centre at the pair's mid-time; the final pass
locates each peak on the sum of the window's and its 3 x 3 neighbours' correlation planes. The final pass
resamples with a quintic B-spline by default (Unser 1999; prefiltered once per pair): on
3 px particles its resampling bias is ~3x below the cubic B-spline's and ~15x below bilinear's.
Whole-pixel lattice steps deform the covered region once and cut the overlapping windows out of
it; other lattices resample window by window. Masked windows are never correlated, nor are
windows without texture (intensity std below ``settings.min_texture`` of the image's, from
summed-area tables: air, the crater), which come out OUTSIDE. Final vectors with a weak
energy-normalised peak (absolute floor, or far below the pass's median) are rejected; where
they cluster they are dropped (OUTSIDE) rather than interpolated from neighbours as unreliable.
"""

# numba's cache (cache=True) is keyed on each kernel's own file, and kernels here call kernels in
# other modules (interpolation, predictor): piv/__init__.py drops the whole package's cache when
# any of its sources changes (compare.jit_cache).

from piv.pair.deformation import PredictorMode
from piv.pair.fft import correlate_windows
from piv.pair.interpolation import Interp
from piv.pair.lattice import pass_lattices
from piv.pair.multipass import PairResult, correlate_pair
from piv.pair.peak import Subpixel, find_peaks

__all__ = ["Interp", "PairResult", "PredictorMode", "Subpixel", "correlate_pair", "correlate_windows", "find_peaks",
           "pass_lattices"]
