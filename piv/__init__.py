"""granflow's PIV: video frames in, a validated FlowField (``source="piv"``) out."""

from compare.jit_cache import drop_stale_cache

drop_stale_cache(__file__)  # kernels call kernels in other files: see compare.jit_cache
