"""Grain tracking: every photoelastic disk of a video detected (``detect``), linked across frames (``link``) and
written as a trajectory of the shared schema (``run``, :mod:`compare.trajectory`)."""
