"""Linking detected disks across frames into tracks, with trackpy (the field's standard linker).

trackpy (Allan et al., ``soft-matter/trackpy``; the optional ``tracking`` extra) solves each frame-to-frame
assignment as a minimum total squared displacement over the candidates within ``search_range`` (Crocker &
Grier 1996).  Two choices are ours:

- **Prediction** (``predict="nearest"``: trackpy's ``NearestVelocityPredict`` rule, on arrays through
  ``trackpy.link_iter``, which spares the per-frame DataFrames): every disk is sought where the velocity of its
  nearest tracked neighbour over the last frame would put it, so the search radius bounds the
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
    from scipy.spatial import cKDTree

    tp = require_trackpy()
    if not (np.isfinite(search_range_px) and search_range_px > 0):
        raise ValueError(f"search_range_px={search_range_px!r} must be a positive distance in px.")
    if int(memory) != memory or memory < 0:
        raise ValueError(f"memory={memory!r} must be a whole number of frames >= 0.")
    if predict not in ("nearest", "none"):
        raise ValueError(f"predict={predict!r}: use 'nearest' (velocity prediction) or 'none'.")
    cols = ("frame", "col", "row", "radius", "size_class", "score", "support")
    kept = {c: [] for c in cols}
    state = {"tree": None, "vel": None}

    def nearest_velocity(t1, particles):
        # trackpy's NearestVelocityPredict on arrays: each disk moves with the last velocity of the disk tracked
        # nearest to it (its own, when it was seen in the last two frames)
        pos = np.array([p.pos for p in particles], float)
        if state["tree"] is None or not len(pos):
            return pos
        t0 = np.array([p.t for p in particles], float)
        _, j = state["tree"].query(pos)
        return pos + state["vel"][j] * (t1 - t0)[:, None]

    def coords():
        last = None
        for k, det in frames:
            if last is not None and k <= last:
                raise ValueError(f"frames must come in increasing order; frame {k} follows {last}.")
            last = k
            for c, v in zip(cols, (np.full(len(det), int(k)), det.col, det.row, det.radius, det.size_class,
                                   det.score, det.support)):
                kept[c].append(np.asarray(v))
            yield int(k), np.column_stack([det.col, det.row, det.size_class.astype(float) * CLASS_GAP])

    labels, prev = [], None
    it = tp.link_iter(coords(), float(search_range_px), memory=int(memory),
                      predictor=nearest_velocity if predict == "nearest" else None)
    for k, lab in it:
        lab = np.asarray(lab, np.int64)
        labels.append(lab)
        if predict == "nearest":
            pos = np.column_stack([kept["col"][-1], kept["row"][-1], kept["size_class"][-1] * CLASS_GAP])
            if prev is not None and len(lab):
                pk, plab, ppos = prev
                common, ia, ib = np.intersect1d(lab, plab, return_indices=True)
                if common.size:
                    state["vel"] = (pos[ia] - ppos[ib]) / float(k - pk)
                    state["tree"] = cKDTree(pos[ia])
            prev = (k, lab, pos)
    if not labels or not sum(len(x) for x in labels):
        return pd.DataFrame({c: np.zeros(0) for c in cols + ("track",)})
    df = pd.DataFrame({c: np.concatenate(kept[c]) for c in cols})
    particle = np.concatenate(labels)
    # ids in the order tracks start
    _, first = np.unique(particle, return_index=True)
    order = np.unique(particle)[np.argsort(first, kind="stable")]
    remap = np.empty(order.max() + 1, np.int64)
    remap[order] = np.arange(order.size)
    df["track"] = remap[particle]
    return df
