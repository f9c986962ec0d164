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

Followed blocks (:mod:`piv.grains.follow`: disks sought at their predictions, ids local to a block) are joined
by :func:`link_blocks`: trackpy links each block's last frame, moved on by its disks' velocities, to the next
block's first.

``memory`` frames a disk may be missed (hidden behind the intruder's edge for a moment, a failed fit) and
keep its id; the frames where it was missed have no detection (the trajectory writes NaN there).
"""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["link_disks", "link_blocks", "CLASS_GAP", "require_trackpy"]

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
    return _table(kept, labels, cols)


def _block_velocity(last, prev):
    """Velocity (px per frame) of each disk of a block's last frame from the frame before (same ids); a disk
    seen once takes its nearest neighbour's."""
    from scipy.spatial import cKDTree

    (k1, d1, id1), (k0, d0, id0) = last, prev
    vc, vr = np.zeros(len(d1)), np.zeros(len(d1))
    common, i1, i0 = np.intersect1d(id1, id0, return_indices=True)
    vc[i1] = (d1.col[i1] - d0.col[i0]) / (k1 - k0)
    vr[i1] = (d1.row[i1] - d0.row[i0]) / (k1 - k0)
    have = np.zeros(len(d1), bool)
    have[i1] = True
    if have.any() and not have.all():
        _, j = cKDTree(np.column_stack([d1.col[have], d1.row[have]])).query(
            np.column_stack([d1.col[~have], d1.row[~have]]))
        vc[~have], vr[~have] = vc[have][j], vr[have][j]
    return vc, vr


def link_blocks(blocks, *, search_range_px: float):
    """Join blocks of followed frames into tracks.

    Parameters
    ----------
    blocks : iterable of lists of (int, Detections, ids)
        Consecutive blocks from :func:`piv.grains.follow.follow_block`, in frame order; ids local to each block.
    search_range_px : float
        Largest distance (px) between where a disk of a block's last frame is predicted (its velocity) and
        where the next block's first frame shows it.

    Returns
    -------
    pandas.DataFrame
        As :func:`link_disks`.
    """

    tp = require_trackpy()
    if not (np.isfinite(search_range_px) and search_range_px > 0):
        raise ValueError(f"search_range_px={search_range_px!r} must be a positive distance in px.")
    cols = ("frame", "col", "row", "radius", "size_class", "score", "support")
    kept = {c: [] for c in cols}
    tracks = []
    n_tracks = 0
    tail = None                      # the last block's last two frames and its local -> global ids
    for block in blocks:
        block = list(block)
        if not block:
            continue
        local = np.unique(np.concatenate([ids for _, _, ids in block])) if block else np.zeros(0, np.int64)
        glob = np.full(local.size, -1, np.int64)
        k_first, d_first, id_first = block[0]
        if tail is not None and len(tail[0][1]) and len(d_first):
            (k1, d1, id1), to_global = tail[0], tail[2]
            vc, vr = _block_velocity(tail[0], tail[1]) if tail[1] is not None else (0.0, 0.0)
            step = k_first - k1
            a = np.column_stack([d1.col + vc * step, d1.row + vr * step, d1.size_class * CLASS_GAP])
            b = np.column_stack([d_first.col, d_first.row, d_first.size_class * CLASS_GAP])
            labs = [np.asarray(lab) for _, lab in tp.link_iter(iter([(0, a), (1, b)]), float(search_range_px),
                                                               memory=0)]
            la, lb = labs
            common, ia, ib = np.intersect1d(la, lb, return_indices=True)
            glob[np.searchsorted(local, id_first[ib])] = to_global[id1[ia]]
        new = glob < 0
        glob[new] = n_tracks + np.arange(int(new.sum()))
        n_tracks += int(new.sum())
        for k, det, ids in block:
            for c, v in zip(cols, (np.full(len(det), int(k)), det.col, det.row, det.radius, det.size_class,
                                   det.score, det.support)):
                kept[c].append(np.asarray(v))
            tracks.append(glob[np.searchsorted(local, ids)])
        lookup = dict(zip(local.tolist(), glob.tolist()))
        last_ids = block[-1][2]
        to_global = np.full(int(last_ids.max()) + 1 if last_ids.size else 0, -1, np.int64)
        to_global[last_ids] = [lookup[i] for i in last_ids.tolist()]
        tail = (block[-1], block[-2] if len(block) > 1 else None, to_global)
    return _table(kept, tracks, cols)


def _table(kept, tracks, cols):
    """The detections (``kept``: column -> per-frame arrays) as one table, with ``track`` numbered
    0, 1, ... in the order the tracks start (``tracks``: per-frame track ids)."""
    import pandas as pd

    if not tracks or not sum(len(x) for x in tracks):
        return pd.DataFrame({c: np.zeros(0) for c in cols + ("track",)})
    df = pd.DataFrame({c: np.concatenate(kept[c]) for c in cols})
    particle = np.concatenate(tracks)
    _, first = np.unique(particle, return_index=True)
    order = np.unique(particle)[np.argsort(first, kind="stable")]
    remap = np.empty(order.max() + 1, np.int64)
    remap[order] = np.arange(order.size)
    df["track"] = remap[particle]
    return df
