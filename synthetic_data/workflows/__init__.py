"""The composition layer: workflows that join the producers (``piv``, ``dem``) and ``compare`` into one platform.

``cli`` (the ``granflow`` command), ``demo`` (DEM -> video -> PIV -> coarse-graining -> report) and
``match`` (a DEM scene matched to a processed experiment) live here, above every other package: no
library module outside ``synthetic_data.workflows`` imports it (tests and benchmarks may).  It sits in
``synthetic_data`` because the top-level layout is fixed and ``synthetic_data`` already joins the
producers to make ground truth.  None of its modules is imported here, so importing the package stays cheap.
"""
