"""Linking detected disks across frames into tracks, with trackpy (the field's standard linker).

trackpy (Allan et al., ``soft-matter/trackpy``; the optional ``tracking`` extra) solves each frame-to-frame
assignment as a minimum total squared displacement over the candidates within ``search_range`` (Crocker &
Grier 1996).  Two choices are ours:

- **Prediction** (``predict="nearest"``, trackpy's ``NearestVelocityPredict``): every disk is sought where the
  velocity of its nearest tracked neighbour over the last frame would put it, so the search radius bounds the
  *change* of displacement between frames, not the displacement.  Next to an intruder at the paper's speeds
  (4 m/s, 2333 frames/s, 0.4 mm/px: 4 px per frame) the grains move several px per frame but change that by
  well under a px, while neighbouring disks are a diameter (10-30 px) apart.
- **Size classes never mix**: the class enters as a third coordinate ``CLASS_GAP`` px apart, beyond any
  search range, so a small disk is never linked to a large one.

``memory`` frames a disk may be missed (hidden behind the intruder's edge for a moment, a failed fit) and
keep its id; the frames where it was missed have no detection (the trajectory writes NaN there).
"""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["link_disks", "CLASS_GAP", "require_trackpy"]

log = logging.getLogger(__name__)

CLASS_GAP = 1.0e5   # px between the size classes' planes: farther than any search range


def require_trackpy():
    """trackpy, or an ImportError naming the extra that installs it."""
    try:
        import trackpy
    except ImportError as exc:  # pragma: no cover - the test extra installs it
        raise ImportError("grain linking needs trackpy: pip install 'granflow[tracking]' (or pip install trackpy)."
                          ) from exc
    trackpy.quiet()            # trackpy reports every frame on its own logger otherwise
    return trackpy


def link_disks(frames, *, search_range_px: float, memory: int = 2, predict: str = "nearest"):
    """Link the disks of consecutive frames into tracks.

    Parameters
    ----------
    frames : iterable of (int, Detections)
        Frame index and that frame's :class:`piv.grains.detect.Detections`, in increasing frame order
        (consumed lazily: detection can stream into linking).
    search_range_px : float
        Largest distance (px) between a disk and where it is sought in the next frame: the displacement
        itself without prediction, its change between frames with it.  Keep it below half the smallest
        disk's diameter so that no two neighbours compete.
    memory : int
        Frames a disk may go undetected and keep its track.
    predict : {"nearest", "none"}
        trackpy's nearest-neighbour velocity prediction, or none (the search is centred on the last position).

    Returns
    -------
    pandas.DataFrame
        One row per detection: ``frame``, ``col``, ``row``, ``radius`` (px), ``size_class``, ``score``,
        ``support`` and ``track`` (int, ids in the order the tracks start).
    """
    import pandas as pd

    tp = require_trackpy()
    if not (np.isfinite(search_range_px) and search_range_px > 0):
        raise ValueError(f"search_range_px={search_range_px!r} must be a positive distance in px.")
    if int(memory) != memory or memory < 0:
        raise ValueError(f"memory={memory!r} must be a whole number of frames >= 0.")
    if predict not in ("nearest", "none"):
        raise ValueError(f"predict={predict!r}: use 'nearest' (velocity prediction) or 'none'.")
    pos = ["col", "row", "cls"]

    def tables():
        last = None
        for k, det in frames:
            if last is not None and k <= last:
                raise ValueError(f"frames must come in increasing order; frame {k} follows {last}.")
            last = k
            yield pd.DataFrame({"frame": np.full(len(det), int(k)), "col": det.col, "row": det.row,
                                "cls": det.size_class.astype(float) * CLASS_GAP, "radius": det.radius,
                                "size_class": det.size_class, "score": det.score, "support": det.support})

    kw = dict(memory=int(memory), pos_columns=pos, t_column="frame", link_strategy="auto")
    if predict == "nearest":
        it = tp.predict.NearestVelocityPredict(pos_columns=pos).link_df_iter(tables(), float(search_range_px), **kw)
    else:
        it = tp.link_df_iter(tables(), float(search_range_px), **kw)
    parts = [f for f in it if len(f)]
    if not parts:
        return pd.DataFrame({c: np.zeros(0) for c in ("frame", "col", "row", "radius", "size_class", "score",
                                                       "support", "track")})
    df = pd.concat(parts, ignore_index=True).drop(columns="cls")
    # ids in the order tracks start (trackpy's are already, but say so rather than rely on it)
    first = df.groupby("particle")["frame"].min().sort_values(kind="stable")
    remap = pd.Series(np.arange(first.size), index=first.index)
    df["track"] = remap.loc[df["particle"].to_numpy()].to_numpy()
    return df.drop(columns="particle")
