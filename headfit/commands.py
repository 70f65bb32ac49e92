"""What each `headfit` subcommand does: its arguments (parsed by `headfit.cli`) to
a call of the stage's function. Library code raises; `headfit.cli.main` turns a
`HeadfitError` into a one-line message."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger

log = get_logger()


def set_threads(n: int) -> None:
    """Pass the rule's thread budget to the libraries that would otherwise take all cores."""
    import cv2

    cv2.setNumThreads(max(1, n))


def cmd_frames(args: argparse.Namespace) -> None:
    from headfit.capture.frames import FramesConfig, run

    set_threads(args.threads)
    cfg = FramesConfig(
        n_frames=args.n_frames,
        min_frames=args.min_frames,
        min_photos=args.min_photos,
        max_side=args.max_side,
        max_photo_side=args.max_photo_side,
        jpeg_quality=args.jpeg_quality,
        allow_truncated=args.allow_truncated,
    )
    run(args.input, args.out_dir, cfg)


def cmd_samples(args: argparse.Namespace) -> None:
    from headfit.capture.samples import load_samples

    if args.sheet[0] == "init":
        from headfit.capture.samples_init import run as init

        if len(args.sheet) != 2:
            raise HeadfitError("usage: headfit samples init DIR [--out SHEET]")
        found = init(args.sheet[1], args.out, args.min_photos)
        df = load_samples(args.out)  # the sheet it wrote passes the checks
        print(
            f"{args.out}: {len(df)} samples, {df['subject'].nunique()} subjects; "
            f"{len(found.skipped)} items skipped (named above)"
        )
        return
    if len(args.sheet) != 1:
        raise HeadfitError("usage: headfit samples SHEET, or headfit samples init DIR")
    args.sheet = Path(args.sheet[0])
    df = load_samples(args.sheet, base=args.base)
    print(f"{args.sheet}: {len(df)} samples, {df['subject'].nunique()} subjects: OK")


def cmd_model_build_open(args: argparse.Namespace) -> None:
    from headfit.models.build_open import build_open_model, default_output

    build_open_model(args.out or default_output(), wheel_path=args.wheel, cache_dir=args.cache)


def model_summary(spec: str) -> dict:
    """What `headfit model info` reports."""
    from headfit.models.measures import head_measures
    from headfit.models.model import load_model

    model = load_model(spec)
    m = head_measures(model)
    return {
        "name": model.name,
        "licence": model.licence,
        "n_vertices": model.n_vertices,
        "n_faces": int(len(model.faces)),
        "n_components": model.n_components,
        "variance_kept": model.provenance.get("variance_kept"),
        "n_landmarks": int(model.landmark_valid.sum()),
        "regions": {k: int(v.sum()) for k, v in model.regions.items()},
        "mean_breadth_mm": round(m["breadth_mm"], 2),
        "mean_length_mm": round(m["length_mm"], 2),
        "mean_height_mm": round(m["height_mm"], 2),
    }


def cmd_model_info(args: argparse.Namespace) -> None:
    info = model_summary(args.model)
    if args.json:
        print_json(info)
        return
    for k, v in info.items():
        print(f"{k:>16}: {v}")


def cmd_model_zones(args: argparse.Namespace) -> None:
    from headfit.core import atomic
    from headfit.core.images import to_u8, write_png
    from headfit.models.model import load_model
    from headfit.texture.scalpmap import zones_picture

    if not 64 <= args.size <= 4096:
        raise SystemExit(f"model zones: --size must be in [64, 4096], got {args.size}")
    if args.out.suffix.lower() != ".png":
        raise SystemExit(f"model zones: --out must be a .png file, got {args.out}")
    img = to_u8(zones_picture(load_model(args.model), args.size))
    with atomic.atomic_file(args.out, ".png") as tmp:  # never a half-written picture
        write_png(tmp, img)


def cmd_model_sample(args: argparse.Namespace) -> None:
    from headfit.core.meshio import write_ply
    from headfit.models.model import load_model

    model = load_model(args.model)
    args.out.mkdir(parents=True, exist_ok=True)
    for i in range(args.n):
        alpha = model.sample_alpha(args.seed + i, sd=args.sd)
        write_ply(args.out / f"sample_{args.seed + i:04d}.ply", model.shape(alpha), model.faces)
    print(f"wrote {args.n} meshes (model space, mm) to {args.out}")


def cmd_model_convert(args: argparse.Namespace) -> None:
    from headfit.models.loaders import load_any

    kw: dict = {}
    if args.format in ("uhm", "lyhm", "bfm2009", "bfm2017"):
        if args.landmarks is None:
            raise HeadfitError(f"--landmarks is required for {args.format}")
        kw["landmarks"] = args.landmarks
    if args.format == "flame":
        if args.embedding is None:
            raise HeadfitError("--embedding (flame_static_embedding.pkl) is required for flame")
        kw["embedding"] = args.embedding
        kw["masks"] = args.masks
    if args.format == "uhm":
        if args.unit_mm is None:
            raise HeadfitError("--unit-mm is required for uhm (UHM is not in millimetres)")
    if args.unit_mm is not None and args.format != "flame":
        kw["unit_mm"] = args.unit_mm
    model = load_any(args.format, args.input, **kw)
    model.save(args.out)
    print(f"wrote {args.out}: V={model.n_vertices} K={model.n_components}")


def cmd_landmarks(args: argparse.Namespace) -> None:
    from headfit.faces.landmarks import LandmarksConfig, run

    run(args.frames, args.out, options_of(LandmarksConfig, args), video=args.video)


def cmd_synth(args: argparse.Namespace) -> None:
    from headfit.synth.synth import SynthConfig, run

    cfg = SynthConfig(
        seed=args.seed,
        session=args.session,
        model=args.model,
        n_frames=args.frames,
        width=args.width,
        height=args.height,
        fps=args.fps,
        azimuth_span_deg=args.azimuth_span,
        out_of_span_mm=args.out_of_span,
        hair=args.hair,
        hair_colour=args.hair_colour,
        hair_recede_mm=args.hair_recede_mm,
        scalp=args.scalp,
        motion_blur=args.motion_blur,
        noise_sd=args.noise,
        exposure_drift=args.exposure_drift,
        workers=args.workers,
        lidar=args.lidar,
        lesion_mm=args.lesion,
        top_pass=args.top_pass,
        top_elevation_deg=args.top_elevation,
        sway_mm=args.sway_mm,
        sway_deg=args.sway_deg,
    )
    run(cfg, args.out)


def options_of(cls: type, args: argparse.Namespace):
    import dataclasses

    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})


def cmd_sfm(args: argparse.Namespace) -> None:
    from headfit.recon.sfm import SfmConfig, run

    set_threads(args.threads)
    run(
        args.frames,
        args.out_dir,
        options_of(SfmConfig, args),
        video=args.video,
        ground_truth=args.ground_truth or None,
        stop_after=args.stop_after,
    )


def cmd_dense(args: argparse.Namespace) -> None:
    from headfit.recon.dense_stage import run
    from headfit.recon.views import DenseConfig

    set_threads(args.threads)
    run(
        args.frames,
        args.sfm,
        args.out_dir,
        options_of(DenseConfig, args),
        ground_truth=args.ground_truth or None,
    )


def cmd_mesh(args: argparse.Namespace) -> None:
    from headfit.recon.mesh import MeshConfig, run

    run(
        args.mesh_raw,
        args.out,
        options_of(MeshConfig, args),
        sfm_dir=args.sfm,
        frames_meta=args.frames_meta,
        ground_truth=args.ground_truth or None,
    )


def cmd_silhouettes(args: argparse.Namespace) -> None:
    from headfit.recon.segment import SilhouetteConfig
    from headfit.recon.silhouettes import run, sampled_frames

    frames = sampled_frames(args.allpose) if args.allpose else None
    run(
        args.mesh,
        args.sfm,
        args.out_dir,
        threads=args.threads,
        frames=frames,
        cfg=options_of(SilhouetteConfig, args),
        frames_dir=args.frames,
        hull_points=args.hull,
    )


def cmd_import(args: argparse.Namespace) -> None:
    from headfit.recon.importers import run

    run(
        args.reconstruction,
        args.frames_meta,
        args.sfm_out,
        args.dense_out,
        ground_truth=args.ground_truth or None,
    )


def fit_config_of(args: argparse.Namespace):
    from headfit.fit.config import FitConfig

    return options_of(FitConfig, args)


def cmd_stage1(args: argparse.Namespace) -> None:
    from headfit.fit.stage1 import stage1

    set_threads(args.threads)
    stage1(
        args.mesh,
        args.sfm,
        args.landmarks,
        args.out_dir,
        fit_config_of(args),
        args.video,
        args.threads,
    )


def cmd_allpose(args: argparse.Namespace) -> None:
    from headfit.fit.sampling import allpose

    allpose(args.stage1, args.sfm, args.out, fit_config_of(args), frames_meta=args.frames_meta)


def cmd_stage2(args: argparse.Namespace) -> None:
    from headfit.fit.stage2 import reuse, stage2

    set_threads(args.threads)
    if args.reference:
        reuse(
            args.reference,
            args.mesh,
            args.sfm,
            args.landmarks,
            args.out_dir,
            fit_config_of(args),
            args.video,
            args.threads,
        )
    else:
        stage2(
            args.stage1,
            args.allpose,
            args.silhouettes,
            args.mesh,
            args.sfm,
            args.out_dir,
            fit_config_of(args),
            args.video,
            args.threads,
            frames_dir=args.frames,
        )


def cmd_overlays(args: argparse.Namespace) -> None:
    from headfit.fit.overlays import run

    set_threads(args.threads)
    run(args.mesh_sfm, args.sfm, args.frames, args.poses, args.out_dir, args.max_side, args.threads)


def cmd_texture(args: argparse.Namespace) -> None:
    from headfit.texture.texture import TextureConfig, run

    cfg = options_of(TextureConfig, args)
    set_threads(cfg.threads)
    run(
        args.mesh,
        args.poses,
        args.frames,
        args.out_dir,
        cfg,
        g_mesh=args.g_mesh,
        skin_mesh=args.skin_mesh,
    )


def cmd_texture_truth(args: argparse.Namespace) -> None:
    from headfit.core import atomic
    from headfit.texture.truth import evaluate

    rec = evaluate(
        args.texture_dir, args.mesh, args.poses, args.ground_truth, args.sfm, args.frames_meta
    )
    atomic.write_json(args.out, rec)


def cmd_compare(args: argparse.Namespace) -> None:
    from headfit.texture.compare import CompareConfig, run

    n = len(args.texture)
    if len(args.mesh) != n or len(args.label) != n or (args.metrics and len(args.metrics) != n):
        raise SystemExit("compare: give --texture, --mesh, --label (and --metrics) once per visit")
    run(
        args.texture,
        args.mesh,
        args.label,
        args.out_dir,
        args.metrics or None,
        options_of(CompareConfig, args),
        subject=args.subject or "",
        page=args.page,
    )


def cmd_evaluate(args: argparse.Namespace) -> None:
    from headfit.evaluate.evaluation import evaluate

    evaluate(
        args.fit_dir,
        args.mesh,
        args.sfm,
        args.landmarks,
        args.frames_meta,
        args.out,
        annotations=args.annotations or None,
        ground_truth=args.ground_truth or None,
        model_spec=args.model,
        video=args.video,
        lidar=args.lidar or None,
        masks=args.masks or None,
        masks_orientation=args.masks_orientation,
    )


def cmd_qc(args: argparse.Namespace) -> None:
    from headfit.evaluate.qc import QcConfig, run

    run(
        args.video_dir,
        args.out,
        options_of(QcConfig, args),
        model_spec=args.model,
        video=args.video,
    )


def cmd_page(args: argparse.Namespace) -> None:
    from headfit.evaluate.page import run

    run(args.video_dir, args.out, args.glb, args.outer_glb, video=args.video)


def cmd_plots(args: argparse.Namespace) -> None:
    from headfit.evaluate.plots import run

    run(args.fit_dir, args.metrics, args.out_dir, title=args.title)


def cmd_tables(args: argparse.Namespace) -> None:
    from headfit.evaluate.tables import run

    run(
        args.samples,
        args.results,
        args.out_dir,
        print_tables=args.print,
        finished_sheet=args.finished_sheet,
        include=args.include,
    )


def cmd_diff_results(args: argparse.Namespace) -> None:
    from headfit.core.reruns import compare

    for d in (args.a, args.b):
        if not d.is_dir():
            raise InputError(d, "not a results folder")
    diffs = compare(args.a, args.b, rel_tol=args.rel_tol)
    for d in diffs:
        print(f"{d.path}: {d.what}")
    if diffs:
        raise HeadfitError(f"{len(diffs)} files differ between {args.a} and {args.b}")
    print(f"{args.a} and {args.b}: the same outputs (wall times and logs not compared)")


def print_json(record: object) -> None:
    print(json.dumps(record, indent=2, sort_keys=True))
