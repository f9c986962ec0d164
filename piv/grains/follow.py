"""Following disks through a run of frames: each disk sought where its velocity puts it (no full-frame search).

The full-frame detector (:func:`piv.grains.detect.detect_disks`: the edge filter by FFT, every candidate
fitted) costs most of a tracked frame.  Within a *block* of consecutive frames, once the disks are known,
each is sought only near its prediction (:func:`piv.grains.detect.detect_near`: the edge-ring fit started
there, then the same checks and fits):

- the first two frames of a block are detected in full; their disks are paired by mutual nearest
  neighbours closer than ``pair_range`` px (a disk moves less than its radius per frame), which gives each
  a velocity (an unpaired disk takes its nearest paired neighbour's);
- in every later frame a disk is sought at ``last position + velocity x frames since seen``, moved first to
  the edge filter's best whole-px offset within ``search`` px (a disk that accelerated); a disk found updates
  its velocity, one not found coasts for up to ``memory`` frames, then is dropped; the edge-model fit then runs
  once over the frame's followed and new disks together, in one sweep, each whole disk found within ``warm`` px
  of its prediction started there (the last fit moved on);
- disks entering during a block are sought by the full detector in *entry boxes* only: strips along the
  frame's four edges ``entry_width`` px wide (default 3 largest radii) and any box the caller gives (round the
  intruder, behind which disks hide); a disk found there farther than the smallest radius from every followed
  disk is followed from then on.

Block ids are local; :func:`piv.grains.link.link_blocks` joins blocks with trackpy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .detect import Detections, detect_disks, detect_near, edge_model

__all__ = ["follow_block"]


def _pair(c0, r0, c1, r1, reach):
    """Mutual nearest neighbours closer than ``reach`` (px): indices into frame 0 and frame 1."""
    if not (c0.size and c1.size):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    d01, j01 = cKDTree(np.column_stack([c1, r1])).query(np.column_stack([c0, r0]))
    _, j10 = cKDTree(np.column_stack([c0, r0])).query(np.column_stack([c1, r1]))
    i0 = np.flatnonzero((d01 < reach) & (j10[j01] == np.arange(c0.size)))
    return i0, j01[i0]


def _nearest_velocity(c, r, have, vc, vr):
    """Velocities of the disks without one (``~have``): their nearest neighbour's that has one."""
    if have.all() or not have.any():
        return np.where(have, vc, 0.0), np.where(have, vr, 0.0)
    _, j = cKDTree(np.column_stack([c[have], r[have]])).query(np.column_stack([c[~have], r[~have]]))
    vc, vr = vc.copy(), vr.copy()
    vc[~have], vr[~have] = vc[have][j], vr[have][j]
    return vc, vr


def _entries(img, mask, boxes, radii, level, kw):
    """Full detection in each box (row0, row1, col0, col1) px of the frame, in frame coordinates."""
    out = []
    for r0, r1, c0, c1 in boxes:
        r0, c0 = max(int(r0), 0), max(int(c0), 0)
        r1, c1 = min(int(r1), img.shape[0]), min(int(c1), img.shape[1])
        if r1 - r0 < 2 * radii.max() + 4 or c1 - c0 < 2 * radii.max() + 4:
            continue
        sub = None if mask is None else mask[r0:r1, c0:c1]
        if sub is not None and sub.all():
            continue
        d = detect_disks(img[r0:r1, c0:c1], radii, mask=sub, level=level, **kw)
        out.append(Detections(d.col + c0, d.row + r0, d.radius, d.size_class, d.score, d.support))
    return out


def _boxes(shape, width, extra):
    """The entry boxes of a frame: strips ``width`` px wide along its four edges, and ``extra``."""
    nr, nc = shape
    return [(0, width, 0, nc), (nr - width, nr, 0, nc), (0, nr, 0, width), (0, nr, nc - width, nc)] + list(extra or [])


def _new_disks(img, mask, det, boxes, radii, level, kw):
    """Disks of the entry boxes farther than the smallest radius from every disk of ``det`` (and from each other:
    the boxes overlap at the corners)."""
    parts = _entries(img, mask, boxes, radii, level, kw)
    if not parts:
        return Detections.empty()
    new = _concat(parts)
    if len(det) and len(new):
        d, _ = cKDTree(np.column_stack([det.col, det.row])).query(np.column_stack([new.col, new.row]))
        new = _take(new, d > radii.min())
    if len(new) > 1:
        keep = np.ones(len(new), bool)
        for _, j in cKDTree(np.column_stack([new.col, new.row])).query_pairs(radii.min()):
            keep[j] = False
        new = _take(new, keep)
    return new


def _take(d, sel):
    return Detections(d.col[sel], d.row[sel], d.radius[sel], d.size_class[sel], d.score[sel], d.support[sel])


def _concat(parts):
    return Detections(*(np.concatenate([getattr(d, f) for d in parts]) for f in
                        ("col", "row", "radius", "size_class", "score", "support")))


def follow_block(frames, radii_px, *, level: float, memory: int = 2, pair_range: float | None = None,
                 entry_width: float | None = None, search: int = 3, warm: float = 0.5, detect_kw: dict | None = None):
    """Disks of a block of consecutive frames, each with a block-local id.

    Parameters
    ----------
    frames : iterable of (int, image, mask or None[, boxes])
        Frame index (consecutive), grey frame, the pixels to leave out (the intruder, a static mask) and,
        optionally, more entry boxes ``(row0, row1, col0, col1)`` px for that frame.
    radii_px : sequence of float
        Radius of each size class (px).
    level : float
        The disk bodies' floor level (frame counts; :func:`piv.grains.detect.floor_level`).
    memory : int
        Frames a disk may go unfound and still be sought.
    pair_range : float, optional
        Largest displacement (px) between the block's first two frames; default the smallest radius.
    entry_width : float, optional
        Width of the entry strips along the frame's edges (px); default 3 times the largest radius.
    search : int
        Each prediction is first moved to the edge filter's best whole-px offset within +-search px.
    warm : float
        A disk the edge ring finds within this distance (px) of its prediction starts its edge-model fit at the
        prediction (0: every fit starts at the edge ring's centre).
    detect_kw : dict, optional
        More options of the detectors (``profile``, ``max_shift``, ...).

    Yields
    ------
    (k, Detections, ids) : frame index, its disks, and their block-local ids (int64).
    """
    radii = np.asarray(radii_px, float)
    kw = dict(detect_kw or {})
    profile = kw.pop("profile", True)
    full_fit = kw.pop("profile_fit", None)
    # in the followed frames the edge-model fit runs once a frame, over the followed disks and the new ones together
    # (each the others' neighbour), in one sweep started at the predictions: on a moving body-channel pack as
    # accurate as the full detector's two sweeps from the edge ring (0.055 against 0.058 px rms, 20 px disks), at
    # half the cost
    model_kw = {"min_support": kw.get("min_support", 0.4), "max_shift": kw.get("max_shift", 2.0),
                "profile_fit": {"passes": 1, **(full_fit or {})}}
    # from a prediction one round of the edge-ring fit does as well as two (0.223 against 0.224 px rms on a moving
    # dark-field pack) at three quarters of the cost
    # a disk that accelerated is sought within +-search px of its prediction: without it, on the impact video,
    # predictions that outran their decelerating disks fitted the gaps (1.8 % false detections; 0.9 % with 2 px,
    # 0.7 % with 3 px, benchmarks/results/grains.md)
    near_kw = {**kw, "fit": {"rounds": 1, **(kw.get("fit") or {})}, "search": int(search)}
    reach = float(radii.min() if pair_range is None else pair_range)
    st = None         # the block's disks: last position, velocity (px per frame), class, frames unfound, id
    next_id = 0
    prev = prev_ids = None
    ew = float(3.0 * radii.max() if entry_width is None else entry_width)
    for n, item in enumerate(frames):
        k, img, mask = item[:3]
        if n < 2:
            det = detect_disks(img, radii, mask=mask, level=level, profile=profile, profile_fit=full_fit, **kw)
            ids = np.arange(next_id, next_id + len(det))
            vc, vr = np.zeros(len(det)), np.zeros(len(det))
            if n == 1:
                i0, i1 = _pair(prev.col, prev.row, det.col, det.row, reach)
                ids[i1] = prev_ids[i0]
                have = np.zeros(len(det), bool)
                have[i1] = True
                vc[i1], vr[i1] = det.col[i1] - prev.col[i0], det.row[i1] - prev.row[i0]
                vc, vr = _nearest_velocity(det.col, det.row, have, vc, vr)
            next_id = max(next_id, int(ids.max()) + 1 if ids.size else 0)
            prev, prev_ids = det, ids
            st = {"c": det.col.copy(), "r": det.row.copy(), "vc": vc, "vr": vr,
                  "cls": det.size_class.astype(np.int64), "miss": np.zeros(len(det), np.int64), "id": ids.copy()}
        else:
            ahead = st["miss"] + 1.0
            det, src = detect_near(img, st["c"] + st["vc"] * ahead, st["r"] + st["vr"] * ahead, st["cls"], radii,
                                   level=level, mask=mask, profile=False, **near_kw)
            new = _new_disks(img, mask, det, _boxes(img.shape, ew, item[3] if len(item) > 3 else None), radii,
                             level, {**kw, "profile": False})
            if profile:
                # a whole disk found within ``warm`` px of its prediction starts the fit there (the last fit moved on:
                # closer than the edge ring, whose fringes shift it by 0.1-0.25 px), the others where the edge ring put
                # them (a disk cut by the frame's edge fits few sectors: started at the prediction, it kept the last
                # frame's error on dark-field renders)
                pc, pr = (st["c"] + st["vc"] * ahead)[src], (st["r"] + st["vr"] * ahead)[src]
                edge = radii[det.size_class] + 3.0
                whole = ((det.col > edge) & (det.col < img.shape[1] - 1 - edge) & (det.row > edge)
                         & (det.row < img.shape[0] - 1 - edge))
                near = whole & (np.hypot(det.col - pc, det.row - pr) <= warm)
                start = (np.concatenate([np.where(near, pc, det.col), new.col]),
                         np.concatenate([np.where(near, pr, det.row), new.row]))
                both = edge_model(img, _concat([det, new]), radii, blocked=mask, start=start, **model_kw)
                det, new = _take(both, slice(0, len(det))), _take(both, slice(len(det), None))
            ids = st["id"][src]
            found = np.zeros(st["c"].size, bool)
            found[src] = True
            st["vc"][src] = (det.col - st["c"][src]) / ahead[src]
            st["vr"][src] = (det.row - st["r"][src]) / ahead[src]
            st["c"][src], st["r"][src] = det.col, det.row
            st["cls"][src] = det.size_class
            st["miss"][src] = 0
            st["miss"][~found] += 1
            st = {key: v[st["miss"] <= memory] for key, v in st.items()}
            if len(new):
                nid = np.arange(next_id, next_id + len(new))
                next_id += len(new)
                det, ids = _concat([det, new]), np.concatenate([ids, nid])
                # an entering disk moves as its nearest followed neighbour
                have = np.concatenate([np.ones(st["c"].size, bool), np.zeros(len(new), bool)])
                c, r = np.concatenate([st["c"], new.col]), np.concatenate([st["r"], new.row])
                vc, vr = _nearest_velocity(c, r, have, np.concatenate([st["vc"], np.zeros(len(new))]),
                                           np.concatenate([st["vr"], np.zeros(len(new))]))
                st = {"c": c, "r": r, "vc": vc, "vr": vr,
                      "cls": np.concatenate([st["cls"], new.size_class.astype(np.int64)]),
                      "miss": np.concatenate([st["miss"], np.zeros(len(new), np.int64)]),
                      "id": np.concatenate([st["id"], nid])}
        yield int(k), det, np.asarray(ids, np.int64)
