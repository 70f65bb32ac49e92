"""The `headfit` command: one subcommand per pipeline stage.

Library code raises; only this module turns a `HeadfitError` into a one-line
message on stderr and a non-zero exit status (2). Unexpected exceptions keep their
traceback (exit 1), which the Snakemake rule's log records.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from headfit import __version__, commands
from headfit.core.errors import HeadfitError
from headfit.core.log import configure, get_logger

log = get_logger()


def _add_options(p: argparse.ArgumentParser, cls: type) -> None:
    """One flag per field of a stage's config dataclass (`max_image_size` ->
    `--max-image-size`), with the dataclass default."""
    import dataclasses

    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind = type(f.default)
        if kind is bool:
            p.add_argument(
                flag,
                type=lambda x: x.lower() in ("1", "true", "yes"),
                default=f.default,
                metavar="BOOL",
            )
        elif kind is tuple:  # numbers, comma-separated ("" is none: a YAML [])
            p.add_argument(
                flag,
                type=lambda x: tuple(float(v) for v in x.split(",") if v.strip()),
                default=f.default,
                metavar="A,B,C",
                help=f"default {','.join(map(str, f.default))}",
            )
        else:
            p.add_argument(flag, type=kind, default=f.default, help=f"default {f.default}")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("-v", "--verbose", action="count", default=0, help="debug logging")
    p.add_argument("--log", type=Path, default=None, help="also log to this file")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The CLI. With `only`, the config options of that command alone: each stage's
    config lives beside its code, whose imports (SciPy, pycolmap, Open3D) would
    otherwise cost every command a few seconds."""
    import importlib

    parser = argparse.ArgumentParser(
        prog="headfit", description="Full-head morphable model fitting from one video."
    )

    def options(p: argparse.ArgumentParser, ref: str) -> None:
        if only is None or p.prog.split()[-1] == only:
            module, cls = ref.split(":")
            _add_options(p, getattr(importlib.import_module(module), cls))

    parser.add_argument("--version", action="version", version=f"headfit {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("frames", help="sample N upright frames from a video or image folder")
    _add_common(p)
    p.add_argument("--input", type=Path, required=True, help="video file or image folder")
    p.add_argument("--out-dir", type=Path, required=True, help="writes frames/ and frames.json")
    from headfit.capture.frames_config import FramesConfig as fc  # the defaults are its

    p.add_argument("--n-frames", type=int, default=fc.n_frames)
    p.add_argument("--min-frames", type=int, default=fc.min_frames)
    p.add_argument(
        "--min-photos", type=int, default=fc.min_photos, help="the same for a folder of photos"
    )
    p.add_argument("--max-side", type=int, default=fc.max_side, help="longest side (0: keep)")
    p.add_argument(
        "--max-photo-side",
        type=int,
        default=fc.max_photo_side,
        help="photos read at most this long (0: any)",
    )
    p.add_argument("--jpeg-quality", type=int, default=fc.jpeg_quality)
    p.add_argument("--allow-truncated", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.set_defaults(func=commands.cmd_frames)

    p = sub.add_parser("landmarks", help="the subject's face and 68 landmarks in every frame")
    _add_common(p)
    p.add_argument("--frames", type=Path, required=True, help="the frames/ folder")
    p.add_argument("--out", type=Path, required=True, help="landmarks.json")
    p.add_argument("--video", default="", help="name used in messages (subject/video)")
    options(p, "headfit.faces.landmarks:LandmarksConfig")
    p.set_defaults(func=commands.cmd_landmarks)

    p = sub.add_parser(
        "samples", help="check a sample sheet (SHEET), or write one from a folder (init DIR)"
    )
    _add_common(p)
    p.add_argument("sheet", nargs="+", metavar="SHEET | init DIR")
    p.add_argument("--base", type=Path, default=None, help="folder relative paths start from")
    p.add_argument(
        "--out", type=Path, default=Path("samples.tsv"), help="with init: the sheet to write"
    )
    p.add_argument(
        "--min-photos",
        type=int,
        default=12,
        help="with init: a photo folder needs this many readable photos (frames.min_photos)",
    )
    p.set_defaults(func=commands.cmd_samples)

    p = sub.add_parser("model", help="morphable models: build, inspect, sample, convert")
    msub = p.add_subparsers(dest="model_command", required=True, metavar="ACTION")
    q = msub.add_parser("build-open", help="build the open model from MakeHuman CC0 data")
    _add_common(q)
    q.add_argument("--wheel", type=Path, default=None, help="anny-0.6.2 wheel (else pip download)")
    q.add_argument("--cache", type=Path, default=None, help="where pip downloads the wheel")
    q.add_argument("--out", type=Path, default=None, help="default: headfit/data/open_head.npz")
    q.set_defaults(func=commands.cmd_model_build_open)
    q = msub.add_parser("info", help="print a model's size, regions and head measures")
    _add_common(q)
    q.add_argument("model", help="'open' or a model NPZ")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=commands.cmd_model_info)
    q = msub.add_parser("sample", help="write random heads from the prior as PLY")
    _add_common(q)
    q.add_argument("model", help="'open' or a model NPZ")
    q.add_argument("--n", type=int, default=5)
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--sd", type=float, default=1.0, help="scale of the prior")
    q.add_argument("--out", type=Path, required=True)
    q.set_defaults(func=commands.cmd_model_sample)
    q = msub.add_parser("zones", help="draw a model's scalp zones on the scalp map (PNG)")
    _add_common(q)
    q.add_argument("model", help="'open' or a model NPZ")
    q.add_argument("--out", type=Path, required=True, help="a PNG")
    q.add_argument("--size", type=int, default=512)
    q.set_defaults(func=commands.cmd_model_zones)
    q = msub.add_parser("convert", help="convert a UHM/FLAME/LYHM/BFM model to headfit NPZ")
    _add_common(q)
    q.add_argument("format", choices=["uhm", "flame", "lyhm", "bfm2009", "bfm2017"])
    q.add_argument("input", type=Path)
    q.add_argument("--out", type=Path, required=True)
    q.add_argument("--landmarks", type=Path, help="68 landmarks (UHM pickle or JSON vertex ids)")
    q.add_argument("--embedding", type=Path, help="FLAME static landmark embedding")
    q.add_argument("--masks", type=Path, help="FLAME_masks.pkl (regions)")
    q.add_argument("--unit-mm", type=float, default=None, help="millimetres per model unit")
    q.set_defaults(func=commands.cmd_model_convert)

    p = sub.add_parser("synth", help="render a ground-truth video of a synthetic head")
    _add_common(p)
    from headfit.synth.config import SynthConfig as sc  # the defaults are its

    p.add_argument("--seed", type=int, default=sc.seed, help="the subject")
    p.add_argument("--session", type=int, default=sc.session, help="the capture of that subject")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--model", default=sc.model)
    p.add_argument("--frames", type=int, default=sc.n_frames)
    p.add_argument("--width", type=int, default=sc.width)
    p.add_argument("--height", type=int, default=sc.height)
    p.add_argument("--fps", type=float, default=sc.fps)
    p.add_argument(
        "--azimuth-span", type=float, default=sc.azimuth_span_deg, help="degrees of orbit"
    )
    p.add_argument(
        "--out-of-span", type=float, default=sc.out_of_span_mm, help="RMS mm of deformation"
    )
    from headfit.synth.config import HAIR_COLOURS, HAIRS

    p.add_argument("--hair", choices=HAIRS, default=sc.hair, help="bald, or a style with volume")
    p.add_argument("--hair-colour", choices=HAIR_COLOURS, default=sc.hair_colour)
    p.add_argument(
        "--hair-recede-mm",
        type=float,
        default=sc.hair_recede_mm,
        help="the hairline receded by this many mm at the front and the temples",
    )
    p.add_argument(
        "--scalp",
        choices=["textured", "bald_skin"],
        default=sc.scalp,
        help="the scalp's texture: the face's skin texture, or low-contrast bald skin",
    )
    p.add_argument("--motion-blur", action="store_true")
    p.add_argument("--noise", type=float, default=sc.noise_sd, help="sensor noise sd (levels)")
    p.add_argument("--exposure-drift", type=float, default=sc.exposure_drift)
    p.add_argument("--workers", type=int, default=sc.workers, help="rendering processes")
    p.add_argument("--lidar", action="store_true", help="also write truth/lidar.db3")
    p.add_argument("--lesion", type=float, default=sc.lesion_mm, help="radius (mm) of a lesion")
    p.add_argument(
        "--top-pass",
        type=float,
        default=sc.top_pass,
        help="share of the frames spent on a pass over the top of the head (0: none)",
    )
    p.add_argument(
        "--top-elevation",
        type=float,
        default=sc.top_elevation_deg,
        help="the top pass's elevation (degrees)",
    )
    p.add_argument(
        "--sway-mm",
        type=float,
        default=sc.sway_mm,
        help="the sitter's sway: the head's largest drift from its mean position (mm)",
    )
    p.add_argument(
        "--sway-deg",
        type=float,
        default=sc.sway_deg,
        help="the sitter's largest turn from the mean orientation (degrees)",
    )
    p.set_defaults(func=commands.cmd_synth)

    p = sub.add_parser("sfm", help="structure from motion (resumable): sfm/model, summary.json")
    _add_common(p)
    p.add_argument("--frames", type=Path, required=True, help="the frames/ folder")
    p.add_argument("--out-dir", type=Path, required=True, help="the sfm/ folder")
    p.add_argument("--video", default="", help="name used in messages (subject/video)")
    p.add_argument("--ground-truth", default="", help="synthetic truth folder: pose errors")
    p.add_argument("--stop-after", choices=["", "features", "matches"], default="")
    options(p, "headfit.recon.sfm_config:SfmConfig")
    p.set_defaults(func=commands.cmd_sfm)

    p = sub.add_parser("dense", help="depth maps (resumable), fused.ply, mesh_raw.ply")
    _add_common(p)
    p.add_argument("--frames", type=Path, required=True, help="the frames/ folder")
    p.add_argument("--sfm", type=Path, required=True, help="the sfm/ folder")
    p.add_argument("--out-dir", type=Path, required=True, help="the dense/ folder")
    p.add_argument("--ground-truth", default="", help="synthetic truth folder: mesh errors")
    options(p, "headfit.recon.views:DenseConfig")
    p.set_defaults(func=commands.cmd_dense)

    p = sub.add_parser("mesh", help="filter mesh_raw.ply into G (pymeshlab)")
    _add_common(p)
    p.add_argument("--mesh-raw", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True, help="mesh/G.ply")
    p.add_argument("--sfm", type=Path, default=None, help="the sfm/ folder (for --ground-truth)")
    p.add_argument("--frames-meta", type=Path, default=None, help="frames.json (ground truth)")
    p.add_argument("--ground-truth", default="", help="synthetic truth folder: G's errors")
    options(p, "headfit.recon.mesh:MeshConfig")
    p.set_defaults(func=commands.cmd_mesh)

    p = sub.add_parser("silhouettes", help="mask of G in the sampled (or every registered) frame")
    _add_common(p)
    p.add_argument("--mesh", type=Path, required=True, help="mesh/G.ply")
    p.add_argument("--sfm", type=Path, required=True, help="the sfm/ folder")
    p.add_argument(
        "--allpose",
        type=Path,
        default=None,
        help="fit/allpose.json: cast only its sampled frames (default: every registered frame)",
    )
    p.add_argument(
        "--frames",
        type=Path,
        default=None,
        help="the frames/ folder (refine: image; default: beside --sfm)",
    )
    p.add_argument(
        "--hull",
        type=Path,
        default=None,
        help="dense/hull.ply: G's surface near its points is a rim too (the frame decides)",
    )
    p.add_argument("--out-dir", type=Path, required=True, help="the silhouettes/ folder")
    p.add_argument("--threads", type=int, default=1)
    options(p, "headfit.recon.segment:SilhouetteConfig")
    p.set_defaults(func=commands.cmd_silhouettes)

    p = sub.add_parser("import", help="import a COLMAP or Meshroom reconstruction")
    _add_common(p)
    p.add_argument("--reconstruction", required=True, help="colmap:PATH or meshroom:PATH")
    p.add_argument("--frames-meta", type=Path, required=True, help="frames.json")
    p.add_argument("--sfm-out", type=Path, required=True, help="the sfm/ folder")
    p.add_argument("--dense-out", type=Path, default=None, help="the dense/ folder (if a mesh)")
    p.add_argument("--ground-truth", default="")
    p.set_defaults(func=commands.cmd_import)

    def fit_parser(name: str, help_: str) -> argparse.ArgumentParser:
        q = sub.add_parser(name, help=help_)
        _add_common(q)
        q.add_argument("--sfm", type=Path, required=True, help="the sfm/ folder")
        q.add_argument("--video", default="", help="name used in messages (subject/video)")
        q.add_argument("--threads", type=int, default=1)
        options(q, "headfit.fit.config:FitConfig")
        return q

    p = fit_parser("stage1", "fit on the frontal landmarks: fit/stage1.json, S_front.ply")
    p.add_argument("--mesh", type=Path, required=True, help="mesh/G.ply")
    p.add_argument("--landmarks", type=Path, required=True, help="landmarks.json")
    p.add_argument("--out-dir", type=Path, required=True, help="the fit/ folder")
    p.set_defaults(func=commands.cmd_stage1)

    p = fit_parser("allpose", "the frames stage 2 fits: fit/allpose.json")
    p.add_argument("--stage1", type=Path, required=True, help="fit/stage1.json")
    p.add_argument(
        "--frames-meta",
        type=Path,
        default=None,
        help="frames.json (its source type sets fit.allpose_sample: auto; without it, bins)",
    )
    p.add_argument("--out", type=Path, required=True, help="fit/allpose.json")
    p.set_defaults(func=commands.cmd_allpose)

    p = fit_parser("stage2", "all-pose fit with scalp features: S_final, poses.json")
    p.add_argument("--mesh", type=Path, required=True, help="mesh/G.ply")
    p.add_argument("--out-dir", type=Path, required=True, help="the fit/ folder")
    p.add_argument("--stage1", type=Path, default=None, help="fit/stage1.json")
    p.add_argument("--allpose", type=Path, default=None, help="fit/allpose.json")
    p.add_argument("--silhouettes", type=Path, default=None, help="the silhouettes/ folder")
    p.add_argument(
        "--frames", type=Path, default=None, help="the frames/ folder (hair told by its colour)"
    )
    p.add_argument("--reference", default="", help="a fitted head (fit/ or stage2.json) to reuse")
    p.add_argument("--landmarks", type=Path, default=None, help="landmarks.json (--reference)")
    p.set_defaults(func=commands.cmd_stage2)

    p = sub.add_parser("overlays", help="the fitted mesh drawn over the sampled frames")
    _add_common(p)
    p.add_argument("--mesh-sfm", type=Path, required=True, help="fit/S_final_sfm.ply")
    p.add_argument("--sfm", type=Path, required=True)
    p.add_argument("--frames", type=Path, required=True)
    p.add_argument("--poses", type=Path, required=True, help="fit/poses.json")
    p.add_argument("--out-dir", type=Path, required=True, help="the overlays/ folder")
    p.add_argument("--max-side", type=int, default=960)
    p.add_argument("--threads", type=int, default=1)
    p.set_defaults(func=commands.cmd_overlays)

    p = sub.add_parser("texture", help="the video's colour on S_outer: texture/ (OBJ, maps)")
    _add_common(p)
    p.add_argument("--mesh", type=Path, required=True, help="fit/S_outer.ply (model space)")
    p.add_argument(
        "--skin-mesh",
        type=Path,
        help="fit/S_final.ply: a hair layer thinner than texture.skin_below_mm is textured on it",
    )
    p.add_argument("--poses", type=Path, required=True, help="fit/poses.json")
    p.add_argument("--frames", type=Path, required=True)
    p.add_argument("--out-dir", type=Path, required=True, help="the texture/ folder")
    p.add_argument(
        "--g-mesh", type=Path, help="mesh/G.ply: colours where G crosses each texel's normal"
    )
    options(p, "headfit.texture.config:TextureConfig")
    p.set_defaults(func=commands.cmd_texture)

    p = sub.add_parser("texture-truth", help="a texture against a synthetic true albedo")
    _add_common(p)
    p.add_argument("--texture-dir", type=Path, required=True)
    p.add_argument("--mesh", type=Path, required=True, help="fit/S_final.ply")
    p.add_argument("--poses", type=Path, required=True, help="fit/poses.json")
    p.add_argument("--sfm", type=Path, required=True)
    p.add_argument("--frames-meta", type=Path, required=True, help="frames.json")
    p.add_argument("--ground-truth", type=Path, required=True, help="synthetic truth folder")
    p.add_argument("--out", type=Path, required=True, help="a JSON file")
    p.set_defaults(func=commands.cmd_texture_truth)

    p = sub.add_parser("compare", help="scalp maps of a subject's visits: differences, changes")
    _add_common(p)
    p.add_argument(
        "--texture",
        type=Path,
        action="append",
        required=True,
        help="a visit's texture/ folder (first: the reference), once per visit",
    )
    p.add_argument(
        "--mesh",
        type=Path,
        action="append",
        required=True,
        help="its textured surface (texture/surface.ply)",
    )
    p.add_argument("--label", action="append", required=True, help="its name (the video)")
    p.add_argument("--subject", help="the subject's name on its page (default: OUT_DIR's parent)")
    p.add_argument("--page", type=Path, help="the subject's page (default: OUT_DIR/index.html)")
    p.add_argument(
        "--metrics",
        type=Path,
        action="append",
        default=[],
        help="its eval/metrics.json (registration residual)",
    )
    p.add_argument("--out-dir", type=Path, required=True)
    options(p, "headfit.texture.compare:CompareConfig")
    p.set_defaults(func=commands.cmd_compare)

    p = sub.add_parser("evaluate", help="the paper's metrics for one video: eval/metrics.json")
    _add_common(p)
    p.add_argument("--fit-dir", type=Path, required=True)
    p.add_argument("--mesh", type=Path, required=True, help="mesh/G.ply")
    p.add_argument("--sfm", type=Path, required=True)
    p.add_argument("--landmarks", type=Path, required=True)
    p.add_argument("--frames-meta", type=Path, required=True, help="frames.json")
    p.add_argument("--out", type=Path, required=True, help="eval/metrics.json")
    p.add_argument("--annotations", default="", help="anthropometric annotation JSON")
    p.add_argument("--ground-truth", default="", help="synthetic truth folder")
    p.add_argument("--lidar", default="", help="a RealSense recording (.bag/.db3): Table 4")
    p.add_argument("--masks", default="", help="a folder of reference head masks: silhouette IoU")
    p.add_argument(
        "--masks-orientation",
        choices=("auto", "stored", "upright"),
        default="auto",
        help="the masks drawn on the photos as stored or upright (auto: from their size)",
    )
    p.add_argument("--model", default="open")
    p.add_argument("--video", default="")
    p.set_defaults(func=commands.cmd_evaluate)

    p = sub.add_parser("qc", help="a verdict for one video (ok, check, failed): qc.json")
    _add_common(p)
    p.add_argument("--video-dir", type=Path, required=True, help="results/SUBJECT/VIDEO")
    p.add_argument("--out", type=Path, required=True, help="qc.json")
    p.add_argument("--model", default="open")
    p.add_argument("--video", default="")
    options(p, "headfit.evaluate.qc:QcConfig")
    p.set_defaults(func=commands.cmd_qc)

    p = sub.add_parser("page", help="one video's report page (verdict, figures, 3D view)")
    _add_common(p)
    p.add_argument("--video-dir", type=Path, required=True, help="results/SUBJECT/VIDEO")
    p.add_argument("--out", type=Path, required=True, help="page/index.html")
    p.add_argument("--glb", type=Path, required=True, help="page/S_final.glb")
    p.add_argument(
        "--outer-glb", type=Path, default=None, help="page/S_outer.glb (default: beside --glb)"
    )
    p.add_argument("--video", default="")
    p.set_defaults(func=commands.cmd_page)

    p = sub.add_parser("plots", help="the report's plots of one video (residuals, Chamfer)")
    _add_common(p)
    p.add_argument("--fit-dir", type=Path, required=True)
    p.add_argument("--metrics", type=Path, required=True, help="eval/metrics.json")
    p.add_argument("--out-dir", type=Path, required=True, help="the plots/ folder")
    p.add_argument("--title", default="")
    p.set_defaults(func=commands.cmd_plots)

    p = sub.add_parser("tables", help="the cohort's tables from every eval/metrics.json")
    _add_common(p)
    p.add_argument("--samples", type=Path, required=True, help="the sample sheet")
    p.add_argument("--results", type=Path, required=True, help="the results/ folder")
    p.add_argument("--out-dir", type=Path, required=True, help="results/tables")
    p.add_argument("--print", action="store_true", help="print the Markdown tables")
    p.add_argument(
        "--finished-sheet",
        type=Path,
        default=None,
        help="also write the sheet of the videos whose every output exists (after a run)",
    )
    p.add_argument(
        "--include",
        choices=("ok", "check", "all"),
        default="ok",
        help="the QC verdicts whose videos the paper's tables average over (default ok)",
    )
    p.set_defaults(func=commands.cmd_tables)

    p = sub.add_parser(
        "diff-results", help="are two results folders the same (reruns, resumed runs)?"
    )
    _add_common(p)
    p.add_argument("a", type=Path, help="a results/ folder")
    p.add_argument("b", type=Path, help="another results/ folder")
    p.add_argument(
        "--rel-tol",
        type=float,
        default=0.0,
        help="relative difference allowed in JSON numbers (default 0: exact)",
    )
    p.set_defaults(func=commands.cmd_diff_results)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only=command)
    args = parser.parse_args(argv)
    configure(args.verbose, args.log)
    func: Callable[[argparse.Namespace], object] = args.func
    # OpenMP (Open3D, BLAS) reads this when first used, after the lazy imports below:
    # the rule's thread budget, and a fixed summation order for a given budget.
    os.environ["OMP_NUM_THREADS"] = str(max(1, getattr(args, "threads", None) or 1))
    try:
        func(args)
    except HeadfitError as exc:
        log.debug("failed", exc_info=True)
        print(f"headfit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an output folder that cannot be written, a full disk ...
        log.debug("failed", exc_info=True)
        where = exc.filename or "a file"
        print(f"headfit {args.command}: error: {where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
