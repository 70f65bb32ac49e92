"""The fit's options (config section `fit`): one dataclass, its defaults the paper's
where the paper has one. The schema's `fit` section and the CLI's options carry the
same defaults (a test holds them together)."""

from __future__ import annotations

from dataclasses import dataclass

from headfit.core.errors import HeadfitError
from headfit.fit.surface import SURFACE_REGIONS
from headfit.models.model import MorphableModel

SCHEMA_VERSION = 1


JAWLINES = ("none", "frontal", "contour")


ALLPOSE_SAMPLES = ("auto", "bins", "all")


@dataclass
class FitConfig:
    """Options of the fitting stages (config section `fit`); defaults from the paper."""

    model: str = "open"  # `open` or a model NPZ
    iterations: int = 9  # stage 1
    # Stage 2: with features matched across the outline it keeps converging past 9
    # (benchmark scalp error, mean of six videos: 9 / 15 / 25 iterations 0.947 /
    # 0.886 / 0.862 mm, docs/limits.md)
    stage2_iterations: int = 60
    # Stage 2 solves the head's scale in its first `stage2_pose_iterations` only, then
    # holds it (the rigid pose still follows): the alternation converges, and stops
    # once a shape solve moves the head by less than `stage2_tol_mm` (RMS over the
    # vertices); `stage2_iterations` bounds it
    stage2_pose_iterations: int = 15
    stage2_tol_mm: float = 0.05
    # Stage 2 holds S_front's face (model space) with this weight, counted in
    # landmarks. On Livia 1600 made the passes agree better (head 2.19 -> 1.69% of
    # the head's width) and S_final's scalp further from G (Table 3 2.3 / 4.1 ->
    # 3.5 / 6.8 mm; stage 2's last iterate); on the benchmark the scalp got worse
    # (docs/limits.md).
    stage2_face_weight: float = 0.0
    # Stage 2's surface term (`headfit.fit.surface`): G's points as 3D targets of the
    # cranium (face, ears and neck left out, and vertices within
    # `surface_ear_margin_mm` of an ear), with this total weight counted in landmarks
    # (0: G's silhouettes only, the paper); pairs further apart than
    # `surface_max_dist` x the head width are left out. On Livia the silhouette IoU
    # rose from 0.886 / 0.894 to 0.910 / 0.905 (the bun, which no outline feature
    # reached); on the fit benchmark the scalp error fell from 0.924 to 0.870 mm
    # (mean of five, docs/limits.md).
    stage2_surface_weight: float = 3000.0
    surface_max_dist: float = 0.14
    surface_region: str = "cranium"  # cranium | head (all but the neck)
    surface_ear_margin_mm: float = 15.0
    # The hair layer S_outer over S_final (headfit.fit.hair_layer): offsets along
    # S_final's normals out to G over the scalp, at most hair_max_mm, spikes above
    # hair_spike x their ring's median (+2 mm) cut, hair_smooth rounds of smoothing
    hair_max_mm: float = 120.0
    # Stage 2 treats the scalp as hair-covered where G lies further than this
    # outside S_front (smoothed, headfit.fit.hair_cover): there it only pulls the
    # skin head in (0: the whole scalp pulls both ways, onto the hair too)
    hair_min_mm: float = 8.0
    # ... and where its colour is hair's against the face's skin (darker, or another
    # hue, by more than this many of the face's spreads; headfit.fit.hair_colour),
    # read from the frames; 0: by geometry alone
    hair_colour_k: float = 4.0
    hair_spike: float = 2.0
    hair_smooth: int = 2
    lam: float = 100.0  # the prior's weight (lambda), residuals in model mm
    n_components: int = 0  # 0: all of the model's components
    jawline: str = "frontal"  # none | frontal (|yaw| <= jaw_max_yaw_deg) | contour
    jaw_max_yaw_deg: float = 15.0
    # The all-pose sample, the frames stage 2 fits: `bins` (the paper) takes per
    # `azimuth_step_deg` the frame nearest in azimuth within `max_elevation_deg`; `all`
    # takes every registered frame, at any elevation, thinned to `max_sampled_frames`;
    # `auto`: `all` for a photo set (each photo is its own view), `bins` for a video.
    # On Livia `all` made the passes agree (reproducibility 2.22 -> 1.01% of the head's
    # width, docs/limits.md).
    allpose_sample: str = "auto"
    max_sampled_frames: int = 60
    azimuth_step_deg: float = 15.0
    max_elevation_deg: float = 30.0
    scalp_points: int = 13  # 3: the paper's left, top, right; odd n > 3: denser contour
    # weight of a scalp feature against a landmark: 13 scalp features per frame hold
    # the whole upper head against 68 landmarks that hold the face
    scalp_weight: float = 6.0
    scalp_residual: str = "point"  # point: 2D offset; normal: across the contour only
    # normal: where the model outline's normal through its extreme point crosses G's
    # silhouette; extreme: the silhouette's own furthest point (the paper), which
    # slides along a flat contour to its highest bump
    scalp_match: str = "normal"
    scalp_max_offset: float = 0.15  # ignore features further apart than this x head width
    # A frame's scalp features are used only where G's silhouette (grown by 10% of the
    # head's width) holds this share of the projected upper head (else G has a hole
    # there, or is a fragment).
    scalp_min_coverage: float = 0.6
    # skip: no scalp feature where G's silhouette is the rim of a hole in G (its
    # silhouettes mark those pixels); use: every extreme, as the paper. Skipping
    # left the top to the prior and raised a bald-skin subject's scalp error from
    # 2.01 to 2.48 mm (docs/benchmarks.md, "bald"): the rims of G's holes lie near
    # the true outline there.
    scalp_rims: str = "use"
    stage2_start: str = "front"  # front (alpha_front) or mean (the paper's figure 5)
    # S_front's projected landmarks in stage 2: in every sampled frame (the paper) or
    # only where they face the camera
    stage2_landmarks: str = "all"
    # T_opt refines the scale too: Umeyama's scale from landmarks cast onto a jagged
    # G is biased, and the cameras see the true size (the paper's T_opt is rigid).
    pose_scale: bool = True
    min_fit_frames: int = 2
    outlier_factor: float = 3.0  # drop keypoints beyond this times the median error
    # the same for stage 2's scalp features: matched across the outline their errors
    # are small, and 3 times their median dropped the head's sides (docs/limits.md)
    scalp_outlier_factor: float = 10.0
    # The subject's faces, checked against G and the cameras (`headfit.subject`): a
    # face is the subject's when its landmarks lie within `subject_tau` (RMS / the
    # inter-ocular distance) of the consensus of the frames, which must hold at least
    # `subject_min_share` of the frames with a near-frontal face.
    subject_tau: float = 0.15
    subject_min_share: float = 0.5
    # Stage 1 fits on the largest set of fit frames that one head explains within a
    # bound (landmark RMS / IOD, no jawline; RANSAC over pairs of frames): the first
    # of `frame_rms_iod_steps` at which that set is a majority of the fit frames,
    # else `max_frame_rms_iod`, where it must be one. The others are dropped. The
    # tighter bounds leave out dlib's worse faces (turned, seen from above): on the
    # benchmark S_front's face came closer to the truth (docs/limits.md).
    frame_rms_iod_steps: tuple[float, ...] = (0.06, 0.08)
    max_frame_rms_iod: float = 0.12
    # A stage 1 whose fit frames' landmark RMS (no jawline) stays above this share of
    # the inter-ocular distance stops the video: its head would be wrong.
    max_landmark_rms_iod: float = 0.1
    overlay_max_side: int = 960  # overlays are written at this long side (px)

    def __post_init__(self) -> None:
        if self.jawline not in JAWLINES:
            raise HeadfitError(f"fit: jawline must be one of {JAWLINES}, not {self.jawline!r}")
        if self.scalp_residual not in ("normal", "point"):
            raise HeadfitError("fit: scalp_residual must be 'normal' or 'point'")
        if self.stage2_landmarks not in ("all", "visible"):
            raise HeadfitError("fit: stage2_landmarks must be 'all' or 'visible'")
        if self.scalp_match not in ("extreme", "normal"):
            raise HeadfitError("fit: scalp_match must be 'extreme' or 'normal'")
        if self.scalp_rims not in ("skip", "use"):
            raise HeadfitError("fit: scalp_rims must be 'skip' or 'use'")
        if self.allpose_sample not in ALLPOSE_SAMPLES:
            raise HeadfitError(f"fit: allpose_sample must be one of {ALLPOSE_SAMPLES}")
        if self.max_sampled_frames < 2:
            raise HeadfitError("fit: max_sampled_frames must be at least 2")
        if self.stage2_start not in ("front", "mean"):
            raise HeadfitError("fit: stage2_start must be 'front' or 'mean'")
        if self.scalp_points < 3 or self.scalp_points % 2 == 0:
            raise HeadfitError("fit: scalp_points must be odd and at least 3")
        if min(self.iterations, self.stage2_iterations) < 1 or self.lam < 0:
            raise HeadfitError("fit: iterations and stage2_iterations >= 1, lam >= 0")
        if not 0 < self.hair_max_mm <= 300:
            raise HeadfitError(f"fit: hair_max_mm must be in (0, 300] mm, not {self.hair_max_mm}")
        if self.stage2_pose_iterations < 0 or self.stage2_tol_mm < 0:
            raise HeadfitError("fit: stage2_pose_iterations and stage2_tol_mm must be >= 0")
        if self.hair_colour_k < 0:
            raise HeadfitError(f"fit: hair_colour_k must be >= 0, not {self.hair_colour_k}")
        if not 0 <= self.hair_min_mm <= 100:
            raise HeadfitError(f"fit: hair_min_mm must be in [0, 100] mm, not {self.hair_min_mm}")
        if self.hair_spike < 1 or not 0 <= self.hair_smooth <= 100:
            raise HeadfitError(
                f"fit: hair_spike must be at least 1 and hair_smooth in 0..100, not "
                f"{self.hair_spike} and {self.hair_smooth}"
            )
        if self.stage2_face_weight < 0 or self.stage2_surface_weight < 0:
            raise HeadfitError("fit: stage2_face_weight and stage2_surface_weight must be >= 0")
        if self.surface_max_dist <= 0 or self.surface_ear_margin_mm < 0:
            raise HeadfitError("fit: surface_max_dist must be > 0, surface_ear_margin_mm >= 0")
        if self.surface_region not in SURFACE_REGIONS:
            raise HeadfitError(f"fit: surface_region must be one of {SURFACE_REGIONS}")
        if self.azimuth_step_deg <= 0 or self.scalp_outlier_factor <= 0:
            raise HeadfitError("fit: azimuth_step_deg and scalp_outlier_factor must be > 0")
        if self.min_fit_frames < 2:
            raise HeadfitError("fit: min_fit_frames must be at least 2 (one view has no depth)")
        if min(self.subject_tau, self.max_frame_rms_iod, self.max_landmark_rms_iod) <= 0:
            raise HeadfitError(
                "fit: subject_tau, max_frame_rms_iod and max_landmark_rms_iod must be > 0"
            )
        if any(not 0 < b <= self.max_frame_rms_iod for b in self.frame_rms_iod_steps):
            raise HeadfitError(
                "fit: every frame_rms_iod_steps bound must be > 0 and <= max_frame_rms_iod"
            )
        if not 0 < self.subject_min_share <= 1:
            raise HeadfitError("fit: subject_min_share must be in (0, 1]")

    def components(self, model: MorphableModel) -> int:
        k = self.n_components or model.n_components
        return min(k, model.n_components)
