"""The SfM stage's settings (config section `sfm`) and the device and features they
choose."""

from __future__ import annotations

from dataclasses import dataclass, replace

from headfit.core.errors import HeadfitError

GUIDED = ("never", "always", "missed")


@dataclass(frozen=True)
class SfmConfig:
    """Options of the sfm stage (config section `sfm`)."""

    max_image_size: int = 1024  # SIFT runs on frames downscaled to this long side (px)
    max_num_features: int = 2048
    # auto: COLMAP's SIFT on CUDA, OpenCV's on a CPU (about 4x faster than COLMAP's
    # CPU SIFT for the same features); or colmap / opencv
    features: str = "auto"
    # A video of more frames maps every k-th frame only (k = ceil(frames / this); 0:
    # all), and registers the frames between by tracking and PnP (sfm_track.py)
    max_keyframes: int = 125
    first_octave: int = 0  # COLMAP default -1 doubles the image first: 4x the work
    focal_factor: float = 0.8  # initial focal = factor * long side, without metadata
    matching: str = "auto"  # auto: exhaustive for photo folders of <= 200, else sequential
    # sequential matching: each frame with the next `overlap` (the benchmark's
    # keyframes are 2.9 degrees apart: 6 spans 17 degrees; 10 took 70 s more for
    # matching and mapping with no gain in the cameras' accuracy)
    overlap: int = 6
    loop_every: int = 10  # loop closing: exhaustive among every k-th frame (0: off)
    mapper: str = "incremental"  # or "global" (GLOMAP in COLMAP); see the README
    ba_global_ratio: float = 1.6  # incremental: global BA when the model grew by 60%
    # A frame joins the model with at least this many PnP inliers, and this share of
    # its matches (COLMAP's defaults)
    min_pose_inliers: int = 30
    min_pose_inlier_ratio: float = 0.25
    # Photo sets (a folder of images): views metres apart need finer, more numerous
    # features (Livia: 26 of 39 photos registered with the video settings, 38 with
    # these), and a photo seen from few others has fewer inliers to join with.
    photo_max_image_size: int = 1920
    photo_max_num_features: int = 8192
    photo_first_octave: int = -1
    photo_min_pose_inliers: int = 15
    photo_min_pose_inlier_ratio: float = 0.1
    # Guided matching looks again for each pair's matches along the two-view
    # geometry its plain matches gave: never, always, or `missed` (all pairs matched
    # again, guided, when the plain matches' model leaves frames out). Photos metres
    # apart share few features that pass the ratio test alone: every other photo of
    # Livia's pass 1 (20, 18 degrees apart) 15 -> 19 of 20 registered, at five times
    # the matching time (14 -> 71 s), which `missed` spends only on a set that needs
    # it. A video's neighbours are a few degrees apart and have matches to spare.
    guided_matching: str = "never"
    photo_guided_matching: str = "missed"
    # Each photo of a set is metered on its own, and SIFT's threshold is absolute:
    # OpenCV's SIFT sees each photo brightened so that its 99.5th percentile is white
    # (Livia drifting in exposure: 26 -> 31 of 38 registered). Videos are left alone
    # until the benchmark cohort, whose frames it would all change, is rerun with it;
    # COLMAP's extractor (`features: colmap`) never stretches (docs/limits.md).
    stretch_exposure: bool = False
    photo_stretch_exposure: bool = True
    min_registered_fraction: float = 0.5
    # Cameras relative to the head (`headfit.recon.sfm_head`): after the room's
    # model, a model of the head's own features places the cameras, so a sitter who
    # sways does not blur G. The head is what lies within `head_radius` of the median
    # camera distance of the point the cameras look at; SIFT in the disc it projects
    # to (at most `head_max_features` a frame) takes the contrast threshold
    # `head_contrast` (the room's is 0.02: skin is of low contrast). The head's model
    # is used when it registers `head_min_registered` of the keyframes the room's
    # did and the head moved relative to the room by at least `head_min_motion` of
    # the camera distance (95th percentile of its shift; a still sitter's measured
    # 0.28% on the benchmark, a 3 mm sway 0.43%): else the room's cameras stay, placed by more
    # features (a still sitter's figures do not change).
    head_frame: bool = True
    head_radius: float = 0.3
    head_contrast: float = 0.005
    head_max_features: int = 4096
    head_min_registered: float = 0.9
    head_min_motion: float = 0.0035
    # Photos metres apart place a head's model less tightly: Livia's bust, which did
    # not move, measured 1.1% and 0.45% (4.5 and 1.5 mm) on its two passes
    photo_head_min_motion: float = 0.02
    # and only where the disc the head's sphere projects to spans this many pixels
    # of the frame (a 1080p orbit: about 950; 540p: 470)
    head_min_disc_px: int = 500
    seed: int = 0
    # Match and map on one thread. Ceres sums over threads in a run-dependent order,
    # so with several the model changes by about 1e-15 between runs, and a later
    # threshold can turn that into a different G. COLMAP's CPU matcher on two
    # threads now and then writes other matches for a few pairs (two fresh demo
    # runs: 4 of 766 pairs, 439 against 884 matches), and the whole video's result
    # changes; on one thread it took 55 s where two took 64 s here (the machine
    # busy). Features use all `threads` either way (they are deterministic).
    deterministic: bool = True
    threads: int = 1

    def __post_init__(self) -> None:
        if self.features not in ("auto", "colmap", "opencv"):
            raise HeadfitError(
                f"sfm: features must be auto, colmap or opencv, not {self.features!r}"
            )
        if self.max_keyframes < 0:
            raise HeadfitError("sfm: max_keyframes must be >= 0 (0: every frame)")
        if self.matching not in ("auto", "sequential", "exhaustive"):
            raise HeadfitError(
                f"sfm: matching must be auto, sequential or exhaustive, not {self.matching!r}"
            )
        for key in ("guided_matching", "photo_guided_matching"):
            if getattr(self, key) not in GUIDED:
                raise HeadfitError(
                    f"sfm: {key} must be one of {', '.join(GUIDED)}, not {getattr(self, key)!r}"
                )
        if self.mapper not in ("global", "incremental"):
            raise HeadfitError(
                f"sfm: mapper must be 'global' or 'incremental', not {self.mapper!r}"
            )
        if not 0.0 < self.min_registered_fraction <= 1.0:
            raise HeadfitError("sfm: min_registered_fraction must be in (0, 1]")
        if self.overlap < 1 or self.max_image_size < 64 or self.focal_factor <= 0:
            raise HeadfitError("sfm: overlap >= 1, max_image_size >= 64, focal_factor > 0")
        if not 0.05 <= self.head_radius <= 1.0:
            raise HeadfitError(f"sfm: head_radius must be in [0.05, 1], not {self.head_radius}")
        if self.head_max_features < 100 or self.head_min_disc_px < 0:
            raise HeadfitError("sfm: head_max_features must be >= 100, head_min_disc_px >= 0")
        for key in ("head_min_motion", "photo_head_min_motion"):
            if not 0.0 <= getattr(self, key) < 0.1:
                raise HeadfitError(f"sfm: {key} must be in [0, 0.1), not {getattr(self, key)}")
        if not 0.0 < self.head_contrast < 0.1 or not 0.0 < self.head_min_registered <= 1.0:
            raise HeadfitError(
                "sfm: head_contrast must be in (0, 0.1) and head_min_registered in (0, 1]"
            )
        if self.min_pose_inliers < 4 or self.photo_min_pose_inliers < 4:
            raise HeadfitError("sfm: min_pose_inliers and photo_min_pose_inliers must be >= 4")

    def for_source(self, source_type: str | None) -> SfmConfig:
        """The settings that apply to a capture: a photo set's `photo_*` values in place
        of the video ones."""
        if source_type != "images":
            return self
        return replace(
            self,
            max_image_size=self.photo_max_image_size,
            max_num_features=self.photo_max_num_features,
            first_octave=self.photo_first_octave,
            min_pose_inliers=self.photo_min_pose_inliers,
            min_pose_inlier_ratio=self.photo_min_pose_inlier_ratio,
            stretch_exposure=self.photo_stretch_exposure,
            guided_matching=self.photo_guided_matching,
            head_min_motion=self.photo_head_min_motion,
        )


def device():
    import pycolmap

    return pycolmap.Device.cuda if pycolmap.has_cuda else pycolmap.Device.cpu


def feature_backend(cfg: SfmConfig) -> str:
    import pycolmap

    if cfg.features != "auto":
        return cfg.features
    return "colmap" if pycolmap.has_cuda else "opencv"
