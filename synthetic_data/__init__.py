"""Ground truth for granflow: photoelastic-like renders of disks with exactly known motion.

Modules (import the one you need; none is imported here, so ``import synthetic_data`` stays cheap):
``camera`` (calibration, frame rate), ``render`` (frames from particle states), ``flows`` (known
displacement fields in px), ``pairs`` (image pairs and sequences with their truth), ``packing``
(random dense disk packings), ``video`` (video folders with the ``granflow.json`` sidecar, trajectory
rendering), ``scenes`` (built-in test scenes for ``granflow render``), ``analytic_fields`` (steady
FlowFields in metres with known decomposition parameters, for the compare layer).
"""

from compare.jit_cache import drop_stale_cache

drop_stale_cache(__file__)  # kernels call kernels in other files: see compare.jit_cache
