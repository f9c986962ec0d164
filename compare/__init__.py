"""granflow's analysis: FlowFields in (never knowing who produced them), steady field, strain rate,
polar decomposition, verdicts and the report out."""

from compare.jit_cache import drop_stale_cache

drop_stale_cache(__file__)  # kernels call kernels in other files: see compare.jit_cache
