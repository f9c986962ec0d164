"""granflow's DEM: a TOML scene in, trajectories and a coarse-grained FlowField (``source="dem"``) out."""

from compare.jit_cache import drop_stale_cache

drop_stale_cache(__file__)  # kernels call kernels in other files: see compare.jit_cache
