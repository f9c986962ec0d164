"""The ``granflow`` command: thin argument parsing that calls the packages and the workflows.

Each subcommand is one ``_add_<name>(subparsers)`` function that declares its arguments
and sets ``func`` to a ``_run_<name>(args)`` that imports its package lazily (so
``granflow --help`` never pays for numba compilation); :data:`SUBCOMMANDS` lists them all.
Run it as ``granflow`` or ``python -m synthetic_data.workflows.cli``.
"""

from __future__ import annotations

import argparse
import logging
import sys

from compare.provenance import granflow_version

log = logging.getLogger(__name__)


def show_progress(args) -> bool:
    """Progress bars only on a terminal and only when not asked to be quiet."""
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars or info messages")
    p.add_argument("--verbose", "-v", action="store_true", help="debug logging")


def _fresh(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--fresh", action="store_true", help=f"discard the finished work of an interrupted {what} in "
                   "OUTPUT and start over (without it, or --resume, such a run is refused, not lost)")


# ---- subcommands (each owned by its package's issue; keep them thin) --------------------

def _add_batch(sub) -> None:
    p = sub.add_parser("batch", help="a campaign (TOML: videos, DEM scenes and seeds, comparisons) as Dask tasks",
                       description="Run every PIV, DEM run, coarse-graining and comparison of a campaign file as "
                                   "dask.distributed tasks (the `campaign` extra); finished outputs are kept, outputs "
                                   "made from other inputs are refused. docs/design.md, 'Campaigns', gives the format.")
    p.add_argument("campaign", help="campaign TOML file, or a shipped campaign's name (demo)")
    p.add_argument("-o", "--output", metavar="DIR", help="output folder (default: the file's output = key)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="LocalCluster worker processes, one thread each (default: the number of cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use a running Dask scheduler (e.g. tcp://host:8786) "
                   "instead of a LocalCluster; its workers must see the campaign's files")
    p.add_argument("--dry-run", action="store_true", help="check the campaign and list what would run")
    _common(p)
    p.set_defaults(func=_run_batch)


def _run_batch(args) -> int:
    from synthetic_data.workflows.batch import describe, run_campaign

    if not args.verbose:  # the scheduler's own log lines (set up when it is imported) say nothing a user needs
        try:
            import distributed  # noqa: F401
        except ImportError:
            pass  # run_campaign says what to install
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
    summary = run_campaign(args.campaign, output=args.output, scheduler=args.scheduler, workers=args.workers,
                           progress=show_progress(args), dry_run=args.dry_run)
    if not args.quiet:
        print(describe(summary))
    return 0


def _add_coarse_grain(sub) -> None:
    p = sub.add_parser("coarse-grain", help="DEM trajectory -> FlowField (source=dem) on a PIV or bed grid")
    p.add_argument("trajectory", help="trajectory .nc written by `granflow dem run` or `granflow track`")
    p.add_argument("-o", "--output", required=True, help="FlowField .nc to write (atomically)")
    p.add_argument("--like", metavar="PIV.nc", help="use this FlowField's grid (default: a grid over the bed)")
    p.add_argument("--width", metavar="M|matched", help="kernel width (m), or 'matched' to the --like field's final "
                   "PIV window (W/sqrt(12)); default the mean grain diameter")
    p.add_argument("--cutoff", type=float, default=3.0, help="kernel truncation in widths (default 3)")
    p.add_argument("--dx", type=float, metavar="M", help="node spacing (m) of the bed grid (without --like)")
    p.add_argument("--frames", metavar="START:STOP[:STEP]", help="trajectory frames to coarse-grain (default all)")
    p.add_argument("--local-density", action="store_true", help="also write the local density rho (kg m-2)")
    p.add_argument("--normalise", choices=("rho_bar", "local"), default="rho_bar",
                   help="divide momentum by the bed's mean density (default, the paper) or the local one")
    _common(p)
    p.set_defaults(func=_run_coarse_grain)


def _run_coarse_grain(args) -> int:
    frames = None
    if args.frames:
        try:
            frames = slice(*[int(s) if s else None for s in args.frames.split(":")])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--frames {args.frames!r}: write START:STOP[:STEP] with integers, e.g. 0:100:2") from exc
    coarse_grain_file(args.trajectory, args.output, like=args.like, width=args.width, cutoff=args.cutoff,
                      frames=frames, dx=args.dx, local_density=args.local_density, normalise=args.normalise,
                      progress=show_progress(args))
    return 0


def coarse_grain_file(trajectory, output, *, like=None, width=None, cutoff=3.0, frames=None, dx=None,
                      local_density=False, normalise="rho_bar", progress=False):
    """What `granflow coarse-grain` does (and each coarse-graining task of `granflow batch`): the trajectory
    file coarse-grained on the grid of the FlowField file ``like`` (or the bed's), written atomically to
    ``output``; ``width`` in m, or "matched" to ``like``'s final PIV window."""
    from compare.netcdf import open_flowfield, write_flowfield
    from compare.outputs import check_output
    from dem.coarse_grain import coarse_grain, matched_width
    from dem.trajectory import open_trajectory

    check_output(output, kind="file", inputs=[("trajectory", trajectory), ("--like field", like)])
    traj = open_trajectory(trajectory)
    like_ff = open_flowfield(like) if like else None
    if width == "matched":
        if like_ff is None:
            raise ValueError("--width matched needs --like PIV.nc (the window to match).")
        width = matched_width(like_ff)
    elif width is not None:
        try:
            width = float(width)
        except ValueError:
            raise ValueError(f"--width {width!r}: give metres (e.g. 0.0025) or 'matched'.") from None
    ff = coarse_grain(traj, like=like_ff, width=width, cutoff=cutoff, frames=frames, dx=dx,
                      local_density=local_density, normalise=normalise, progress=progress)
    ff.attrs["input"] = str(trajectory)
    write_flowfield(ff, output)
    log.info("wrote %s (%d frames)", output, ff.sizes["time"])
    return output


def _add_compare(sub) -> None:
    p = sub.add_parser("compare",
                       help="FlowFields -> steady state, fits, verdicts: DIR/report.html, fits.nc, summary.json")
    p.add_argument("fields", nargs="*", help="FlowField .nc files; the first is the reference (e.g. the experiment)")
    p.add_argument("--group", nargs="+", action="append", metavar=("LABEL", "FILE"),
                   help="a group of runs compared as one ensemble (mean, spread between runs, verdicts against "
                        "the spread): --group exp a.nc b.nc --group dem c.nc d.nc; the first group is the "
                        "reference; not with positional fields")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="report directory")
    p.add_argument("--label", action="append", help="label of each input, in order (default: file stems)")
    p.add_argument("--pdf", action="store_true", help="also write a deterministic DIR/report.pdf")
    p.add_argument("--grain-mass", type=float, metavar="KG",
                   help="grain mass (kg) for the inertial number (default: the field's, else 1e-4 kg)")
    p.add_argument("--v-fraction", type=float, default=0.15, help="speed threshold as a fraction of v0 (default 0.15)")
    p.add_argument("--any-grid", action="store_true",
                   help="allow fields on different grids (compares curves against r/R only)")
    _common(p)
    p.set_defaults(func=_run_compare)


def _run_compare(args) -> int:
    if args.group and args.fields:
        raise ValueError("give FlowFields either as positional files or as --group LABEL FILE..., not both.")
    if not args.group and not args.fields:
        raise ValueError("give at least one FlowField .nc file (or --group LABEL FILE ...).")
    if args.group:
        bad = [g[0] for g in args.group if len(g) < 2]
        if bad:
            raise ValueError(f"--group {bad[0]} names no file: write --group LABEL FILE [FILE ...].")
        if args.label:
            raise ValueError("--label does not apply to --group (each group's first word is its label).")
    compare_files(args.fields, args.output, labels=args.label, groups=args.group, pdf=args.pdf,
                  grain_mass=args.grain_mass, v_fraction=args.v_fraction, any_grid=args.any_grid,
                  progress=show_progress(args))
    return 0


def compare_files(fields, output, *, labels=None, groups=None, pdf=False, grain_mass=None, v_fraction=0.15,
                  any_grid=False, progress=False):
    """What `granflow compare` does (and each comparison task of `granflow batch`): the FlowField files
    ``fields`` (the first the reference), or the ensembles ``groups`` (``[label, file, ...]`` each: a
    group's runs judged as one, compare.ensemble), analysed and reported into the folder ``output``."""
    from pathlib import Path

    from compare.netcdf import open_flowfield
    from compare.outputs import OutputError, check_output, output_lock
    from compare.report import write_report

    if groups:
        labels = [g[0] for g in groups]
        files = [f for g in groups for f in g[1:]]
    else:
        labels = labels or [Path(f).stem for f in fields]
        files = list(fields)
        if len(labels) != len(files):
            raise ValueError(f"{len(labels)} --label for {len(files)} inputs: give one per input, in order.")
    outdir = check_output(output, kind="folder", inputs=[("input field", f) for f in files])
    written = {(outdir / n).resolve() for n in ("fits.nc", "summary.json", "comparison.json", "report.html",
                                                 "report.pdf")}
    for f in files:
        if Path(f).resolve() in written:
            raise OutputError(f"-o {outdir}: the report writes {outdir / Path(f).name}, which is the input field {f}: "
                              "write the report to another folder.")
    if groups:
        opened = [[open_flowfield(f) for f in g[1:]] for g in groups]
        members = [[Path(f).stem for f in g[1:]] for g in groups]
    else:
        opened = [open_flowfield(f) for f in files]
        members = None
    with output_lock(outdir):
        out = write_report(opened, outdir, labels=labels, pdf=pdf, grain_mass=grain_mass,
                           require_same_grid=not any_grid, steady_kwargs={"v_fraction": v_fraction},
                           progress=progress, member_labels=members)
    log.info("wrote %s", out)
    return out


def _add_render(sub) -> None:
    p = sub.add_parser("render",
                       help="render a synthetic photoelastic video folder from a trajectory or a built-in scene",
                       description="Render frames (16-bit TIFF by default) plus granflow.json and truth.nc into FOLDER "
                                   "from a DEM trajectory .nc or a built-in scene (demo-scene, demo-ogive).")
    p.add_argument("state", metavar="STATE_OR_SCENE", help="trajectory .nc file, or a built-in scene name")
    p.add_argument("-o", "--output", required=True, metavar="FOLDER", help="video folder to write")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="render the first N frames (default: all; "
                   "scenes: 40)")
    p.add_argument("--bit-depth", type=int, default=16, choices=(8, 12, 16), help="bits per pixel (default 16)")
    p.add_argument("--format", default="tif", choices=("tif", "png"), help="frame file format (default tif)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scene and the sensor noise (default 0)")
    p.add_argument("--fps", type=float, default=None, help="camera frame rate in Hz (default: the trajectory's "
                   "frame spacing; scenes: 2333)")
    p.add_argument("--exposure", type=float, default=None, metavar="S", help="exposure time in s for motion blur "
                   "(default: none)")
    p.add_argument("--resume", action="store_true", help="keep frames already in FOLDER, render the rest")
    p.add_argument("--photoelastic", choices=("dark", "bright"), default=None,
                   help="render the physical image model (a DEM trajectory's contact forces, found by overlap with "
                        "its scene's stiffness and law, through a circular polariscope of this field) instead of "
                        "the default look")
    _fresh(p, "render")
    _common(p)
    p.set_defaults(func=_run_render)


def _run_render(args) -> int:
    from pathlib import Path

    import numpy as np

    from synthetic_data.camera import Camera
    from synthetic_data.scenes import SCENES, scene_trajectory
    from synthetic_data.video import render_trajectory

    # 0 is not "the default": `--fps 0` used to become 2333 Hz and `--frames 0` 40 frames, silently
    if args.fps is not None and not (np.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps {args.fps:g}: give the camera frame rate in Hz (> 0), e.g. 2333, or leave it out "
                         "(the trajectory's frame spacing; scenes: 2333 Hz).")
    if args.frames is not None and args.frames < 1:
        raise ValueError(f"--frames {args.frames}: give the number of frames to render (>= 1), or leave it out (all).")
    if args.state in SCENES:
        camera = Camera(fps=args.fps if args.fps is not None else 2333.0)
        traj = scene_trajectory(args.state, n_frames=args.frames if args.frames is not None else 40, seed=args.seed,
                                camera=camera)
    else:
        from dem.trajectory import open_trajectory

        path = Path(args.state)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such trajectory file, and not a built-in scene ({sorted(SCENES)}).")
        traj = open_trajectory(path)
        t = np.asarray(traj["time"].values, float)
        fps = args.fps if args.fps is not None else (1.0 / float(t[1] - t[0]) if t.size > 1 else 2333.0)
        camera = Camera(fps=fps)
    look = {}
    if args.photoelastic:
        from synthetic_data.photoelastic import PhotoelasticStyle

        if args.state in SCENES:
            raise ValueError(f"--photoelastic needs a DEM trajectory (contact forces come from its overlaps); "
                             f"{args.state!r} is a kinematic scene without contacts.")
        look = {"photoelastic": PhotoelasticStyle(field=args.photoelastic), "contact_law": scene_contact_law(traj)}
    out = render_trajectory(traj, camera, args.output, frames=args.frames, progress=show_progress(args),
                            bit_depth=args.bit_depth, fmt=args.format, seed=args.seed, exposure=args.exposure,
                            resume=args.resume, fresh=args.fresh, **look)
    log.info("wrote %s", out)
    return 0


def scene_contact_law(traj):
    """The elastic contact law (``ContactLaw``) of the scene a DEM trajectory was run with.

    The scene itself when its name loads and its hash is the trajectory's ``config_hash``; otherwise the
    trajectory's ``k_n`` and ``model`` with the number-mean diameter and mass of its grains (kind 0),
    ``k = k_n m g / d`` (docs/physics.md §2).
    """
    import numpy as np

    from dem.scene import G, load_scene
    from synthetic_data.photoelastic import ContactLaw

    attrs = traj.attrs
    try:
        scene = load_scene(str(attrs["scene"]))
        if scene.hash() == attrs.get("config_hash"):
            return ContactLaw(k=scene.k, law=scene.contact.model, d_mean=scene.d_mean)
    except Exception:  # noqa: BLE001 - a scene that is not shipped: fall back on the trajectory's own record
        pass
    if "k_n" not in attrs or "model" not in attrs:
        raise ValueError("the trajectory records no k_n / model (not written by granflow dem run?): its contact "
                         "forces cannot be computed; render it without --photoelastic.")
    kind = np.asarray(traj["kind"].values)
    grains = kind == 0 if (kind == 0).any() else np.ones(kind.size, bool)
    d = float(2.0 * np.asarray(traj["radius"].values, float)[grains].mean())
    m = float(np.asarray(traj["mass"].values, float)[grains].mean())
    return ContactLaw(k=float(attrs["k_n"]) * m * G / d, law=str(attrs["model"]), d_mean=d)


def _add_piv(sub) -> None:
    p = sub.add_parser("piv", help="PIV of a frame folder / multi-page TIFF / video into a FlowField .nc",
                       description="Correlate frame pairs (k, k+1) into a FlowField (source=piv). Calibration "
                                   "comes from the granflow.json sidecar; the options below override it.")
    p.add_argument("input", help="folder of frames, multi-page TIFF, video (AVI/MP4) or camera file")
    p.add_argument("-o", "--output", required=True, help="FlowField file to write (.nc)")
    p.add_argument("--fps", type=float, help="camera frame rate (Hz)")
    p.add_argument("--m-per-px", type=float, help="calibration (metres per pixel)")
    p.add_argument("--origin-px", type=float, nargs=2, metavar=("COL", "ROW"),
                   help="pixel column and row of x = z = 0 (impact point on the free surface)")
    p.add_argument("--windows", default="64,32,16", help="window sizes of the passes (px), e.g. 64,32,16")
    p.add_argument("--overlap", type=float, default=0.5, help="window overlap (0..1)")
    p.add_argument("--mask", help="static mask: image (nonzero = masked), JSON polygon of (x, z) in metres, or "
                   "'auto' (everything outside the grain pack: walls, border, empty container)")
    p.add_argument("--intruder-radius", type=float, metavar="M", help="intruder radius (m): track and mask it")
    p.add_argument("--roi", choices=["intruder"], help="correlate only the paper's box about the intruder")
    p.add_argument("--workers", type=int, default=1, help="processes correlating pairs")
    p.add_argument("--try", dest="try_pair", type=int, metavar="K",
                   help="process pair K alone and write diagnostic PNGs into OUTPUT's stem + '_try<K>/'")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in OUTPUT (refused if the "
                   "frames, settings or code differ from that run's)")
    _fresh(p, "run")
    p.add_argument("--skip-bad-frames", action="store_true",
                   help="flag pairs using unreadable frames invalid and go on (default: stop)")
    p.add_argument("--all-frames", action="store_true", help="also process pairs before impact and after rest")
    p.add_argument("--preprocess", metavar="STEPS", default=None,
                   help="comma-separated, in order: background (sequence minimum), background-median, highpass, "
                        "clahe, normalize")
    p.add_argument("--channel", choices=["gray", "red", "green", "blue"], default="gray",
                   help="colour frames: correlate this channel (the one the fringes are in) instead of the grey mix")
    p.add_argument("--triplets", type=int, default=8, metavar="N",
                   help="frame triplets sampled for the truth-free triplet residual (0: none; each costs one pair)")
    _common(p)
    p.set_defaults(func=_run_piv)


def _run_piv(args) -> int:
    from pathlib import Path

    from piv.run import run_piv, try_pair
    from piv.settings import PIVSettings

    try:
        windows = tuple(int(w) for w in str(args.windows).split(","))
    except ValueError:
        raise ValueError(f"--windows {args.windows!r}: give comma-separated whole pixels, e.g. 64,32,16.") from None
    settings = PIVSettings(windows=windows, overlap=args.overlap)
    common = dict(settings=settings, fps=args.fps, m_per_px=args.m_per_px, origin_px=args.origin_px,
                  intruder_radius=args.intruder_radius, mask=args.mask, roi=args.roi, preprocess=args.preprocess,
                  channel=args.channel)
    out = Path(args.output)
    if args.try_pair is not None:
        folder = out.with_name(f"{out.stem}_try{args.try_pair}")
        summary = try_pair(args.input, args.try_pair, folder, **common)
        print(f"pair {summary['pair']}: {summary['ok']} ok, {summary['replaced']} replaced, {summary['masked']} "
              f"masked, {summary['outside']} outside; {summary['n_correlated']} windows in {summary['seconds']:.2f} s")
        for f in summary["files"]:
            print(f)
        return 0
    path = run_piv(args.input, out, workers=args.workers, resume=args.resume, progress=show_progress(args),
                   skip_bad_frames=args.skip_bad_frames, all_frames=args.all_frames, fresh=args.fresh,
                   triplets=args.triplets, **common)
    log.info("wrote %s", path)
    return 0


def _add_track(sub) -> None:
    p = sub.add_parser("track", help="track every photoelastic disk of a video into a trajectory .nc",
                       description="Detect the disks of every frame (sub-pixel centre, radius, size class), link "
                                   "them with trackpy and write a trajectory in the DEM's schema (metres, seconds, "
                                   "z down; NaN where a disk is not seen). Calibration comes from the granflow.json "
                                   "sidecar; the options below override it. Needs the `tracking` extra (trackpy).")
    p.add_argument("input", help="folder of frames, multi-page TIFF, video (AVI/MP4) or camera file")
    p.add_argument("-o", "--output", required=True, help="trajectory file to write (.nc)")
    p.add_argument("--diameters", type=float, nargs="+", required=True, metavar="M",
                   help="disk diameter of each size class (m), increasing, e.g. 0.0043 0.006")
    p.add_argument("--fps", type=float, help="camera frame rate (Hz)")
    p.add_argument("--m-per-px", type=float, help="calibration (metres per pixel)")
    p.add_argument("--origin-px", type=float, nargs=2, metavar=("COL", "ROW"),
                   help="pixel column and row of x = z = 0 (impact point on the free surface)")
    p.add_argument("--mask", help="static mask: image (nonzero = masked), JSON polygon of (x, z) in metres, or "
                   "'auto' (everything outside the grain pack: walls, border, empty container)")
    p.add_argument("--intruder-radius", type=float, metavar="M", help="intruder radius (m): track and mask it")
    p.add_argument("--channel", choices=["gray", "red", "green", "blue"], default="gray",
                   help="colour frames: detect on this channel (the one the disk bodies are brightest in)")
    p.add_argument("--search-range", type=float, metavar="PX",
                   help="linking search radius (px) about the predicted position (default 0.3 of the smallest "
                        "diameter)")
    p.add_argument("--memory", type=int, default=2, help="frames a disk may be missed and keep its track")
    p.add_argument("--thickness", type=float, default=3.18e-3, metavar="M", help="grain thickness (m), for masses")
    p.add_argument("--density", type=float, default=1200.0, metavar="KG_M3", help="grain density (kg m-3)")
    p.add_argument("--rho-bar", type=float, metavar="KG_M2", help="the bed's average areal density (kg m-2); "
                   "default the first frame's tracked mass over the bed area it shows")
    p.add_argument("--level", type=float, metavar="COUNTS", help="the dimmest light of a disk body (frame counts), "
                   "where frames are capped before edges are sought; default measured on the first frame")
    p.add_argument("--workers", type=int, default=1, help="processes detecting disks")
    p.add_argument("--frames", type=int, metavar="N", help="track only the first N frames")
    p.add_argument("--refresh", type=int, metavar="N", help="follow the disks from their predictions in blocks of N "
                   "frames (full detection on 2 frames a block and in entry strips; faster); default every frame")
    p.add_argument("--no-profile", action="store_true", help="skip the edge-model fit of the centres (faster; "
                   "the edge-ring fit's centres)")
    _common(p)
    p.set_defaults(func=_run_track)


def _run_track(args) -> int:
    from compare.outputs import check_output
    from piv.grains.run import track_grains

    check_output(args.output, kind="file", inputs=[("video", args.input)])
    path = track_grains(args.input, args.output, diameters=args.diameters, fps=args.fps, m_per_px=args.m_per_px,
                        origin_px=args.origin_px, intruder_radius=args.intruder_radius, mask=args.mask,
                        channel=args.channel, search_range_px=args.search_range, memory=args.memory,
                        thickness=args.thickness, density=args.density, rho_bar=args.rho_bar, level=args.level,
                        workers=args.workers, frames=args.frames, progress=show_progress(args),
                        refresh=args.refresh, profile=not args.no_profile)
    log.info("wrote %s", path)
    return 0


def _add_dem(sub) -> None:
    p = sub.add_parser("dem", help="DEM simulations of the impact (scenes in dem/scenes)")
    dsub = p.add_subparsers(dest="dem_command", metavar="DEM_COMMAND")
    pp = dsub.add_parser("prepare", help="prepare (or find in the cache) the settled bed of a scene")
    pp.add_argument("scene", help="scene TOML file, or the name of a shipped scene (e.g. demo)")
    pp.add_argument("--cache-dir", default=None, help="packing cache (default $GRANFLOW_CACHE or ~/.cache/granflow)")
    pp.add_argument("--force", action="store_true", help="prepare again even if a cached packing exists, and "
                    "even if the bed is above the size limits (dem.estimate.LIMITS)")
    _common(pp)
    pr = dsub.add_parser("run", help="run the impact and write its trajectory netCDF")
    pr.add_argument("scene", help="scene TOML file, or the name of a shipped scene (e.g. demo)")
    pr.add_argument("-o", "--output", required=True, help="trajectory netCDF to write")
    pr.add_argument("--resume", action="store_true", help="continue an interrupted run from its checkpoint (refused "
                    "if the scene, packing or code differ from that run's)")
    _fresh(pr, "run")
    pr.add_argument("--force", action="store_true", help="run even if the estimated grains, memory or time are "
                    "above the limits (dem.estimate.LIMITS)")
    pr.add_argument("--cache-dir", default=None, help="packing cache (default $GRANFLOW_CACHE or ~/.cache/granflow)")
    pr.add_argument("--engine", choices=("granflow", "lammps"), default="granflow",
                    help="DEM engine: granflow's own (default) or LAMMPS pair granular (the `lammps` extra; "
                    "same scene, packing and trajectory file; no --resume)")
    pr.add_argument("--ranks", type=int, default=1, metavar="N",
                    help="with --engine lammps: MPI ranks (mpirun -np N; default 1, in this process)")
    _common(pr)
    pm = dsub.add_parser("match", help="write a scene matched to a processed experiment (PIV FlowField)")
    pm.add_argument("experiment", help="PIV FlowField netCDF (from `granflow piv`, intruder tracked)")
    pm.add_argument("-o", "--output", required=True, help="scene TOML file to write")
    _common(pm)
    p.set_defaults(func=_run_dem, _dem_parser=p)
    _common(p)


def _run_dem(args) -> int:
    from dem.scene import load_scene

    cmd = getattr(args, "dem_command", None)
    if cmd is None:
        args._dem_parser.print_help()
        return 0
    if cmd == "match":
        return _run_dem_match(args)
    scene = load_scene(args.scene)
    if cmd in ("prepare", "run"):  # a unit slip (a 9 m bed) is refused here, not after days of stepping
        from dem.estimate import check_estimate
        from dem.prepare import cached_packing_path

        cached = cached_packing_path(scene, cache_dir=args.cache_dir) is not None and not (
            cmd == "prepare" and args.force)
        if cmd == "run" or not cached:
            check_estimate(scene, prepare=not cached, run=cmd == "run", force=args.force)
    if cmd == "prepare":
        from dem.prepare import prepare

        pk = prepare(scene, cache_dir=args.cache_dir, progress=show_progress(args), force=args.force)
        where = pk.attrs.get("path", "cache")
        log.info(
            "%s: %d grains, depth %.4g m, packing fraction %.3f (%s)", scene.name, pk.n_grains,
            float(pk.attrs["bed_depth"]), float(pk.attrs["packing_fraction"]),
            "cached" if pk.attrs.get("cache_hit") else f"prepared, saved to {where}")
        return 0
    if cmd == "run" and args.engine == "lammps":
        from dem.lammps import run_lammps

        if args.resume:
            raise ValueError("--resume is for --engine granflow (LAMMPS runs are not checkpointed): rerun without it.")
        out = run_lammps(scene, args.output, ranks=args.ranks, progress=show_progress(args), cache_dir=args.cache_dir)
        log.info("trajectory written to %s", out)
        return 0
    if cmd == "run":
        from dem.run import run_impact

        out = run_impact(scene, args.output, resume=args.resume, progress=show_progress(args),
                         cache_dir=args.cache_dir, fresh=args.fresh)
        log.info("trajectory written to %s", out)
        return 0
    raise ValueError(f"unknown dem command {cmd!r}; use prepare or run.")


def _run_dem_match(args) -> int:
    from compare.outputs import check_output
    from synthetic_data.workflows.match import match_experiment

    check_output(args.output, kind="file", inputs=[("experiment", args.experiment)])
    scene = match_experiment(args.experiment, args.output)
    log.info("wrote %s (R = %.4g m, v0 = %.4g m/s)", args.output,
                                       scene.intruder.radius, scene.intruder.v0)
    return 0


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the whole pipeline on the shipped demo scene: DEM -> video -> PIV -> compare")
    p.add_argument("-o", "--output", required=True, help="folder for everything the demo writes")
    p.add_argument("--scene", default="demo", help="scene to run (default the shipped demo, packing included)")
    p.add_argument("--workers", type=int, default=2, help="PIV worker processes (default 2)")
    p.add_argument("--resume", action="store_true", help="keep the stages already finished in OUTPUT")
    _fresh(p, "demo")
    _common(p)
    p.set_defaults(func=_run_demo)


def _run_demo(args) -> int:
    """DEM run -> photoelastic video -> PIV (tracking included) -> coarse-graining on the PIV grid -> report."""
    from synthetic_data.workflows.demo import run_demo

    report, timings = run_demo(args.output, scene=args.scene, workers=args.workers, resume=args.resume,
                               progress=show_progress(args), fresh=args.fresh)
    print(f"granflow demo: report written to {report / 'report.html'} "
          f"({sum(timings.values()):.0f} s: " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + ")")
    return 0


# every subcommand, in the order `granflow --help` lists them
SUBCOMMANDS = (_add_batch, _add_coarse_grain, _add_compare, _add_dem, _add_demo, _add_piv, _add_render, _add_track)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="granflow",
        description="Granular impact: PIV of high-speed video and 2D DEM, compared on one grid.",
    )
    parser.add_argument("--version", action="version", version=f"granflow {granflow_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError, ImportError, RuntimeError) as exc:
        # Library errors already say what to fix, and OSErrors name their file; no traceback.
        if args.verbose:
            raise
        print(f"granflow {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"granflow {args.command}: interrupted; finished work is on disk (use --resume).", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
