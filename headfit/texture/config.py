"""The texture stage's options (config section `texture`)."""

from __future__ import annotations

from dataclasses import dataclass

from headfit.core.errors import ConfigError


@dataclass(frozen=True)
class TextureConfig:
    model: str = "open"
    size: int = 2048  # texture side, texels
    frame_step: int = 2  # every other registered frame (1: all of them)
    max_frames: int = 90  # at most this many frames (a larger step); 0: no limit
    depth_scale: float = 0.125  # visibility depth map, relative to the frame
    min_cos: float = 0.01  # grazing views count (weight cos^2) where nothing better sees
    exposure: bool = True  # per-frame, per-channel gains
    delight: str = "lambert"  # or "none"
    gain_texel_step: int = 48  # subsample for the gains and the light fit
    edge_margin: float = 0.006  # views nearer S_outer's outline weigh less (frame widths)
    # Views whose ray through the texel misses S_outer shrunk by this much (mm) take
    # no weight: a surface standing a few mm proud of the head (the crown seen edge
    # on, where G is fused from grazing views) shows the room behind the head there.
    outline_inset_mm: float = 3.0
    # A hair layer thinner than this (mm) is textured on the skin head S_final (it is
    # within G's noise: bumps a bald head's G stands on), the full layer from twice
    # it, blended between; 0: S_outer as given. On the texture benchmark's bald
    # heads S_outer's bumps raised the largest albedo error from 6.46 to 8.20 levels.
    skin_below_mm: float = 2.0
    onto_g_mm: float = 6.0  # colours from G along each texel's normal, this far at most
    # The scalp map's hair map (headfit.texture.hairmap): hair where the albedo is
    # darker than the subject's skin (forehead and cheeks) or of another hue by more
    # than hair_k of the skin's spreads; skin within skin_k; undecided between, and
    # where the hair layer is thicker than hair_layer_mm but the colour is skin's.
    # On a short-haired synthetic head 3 / 1.5 read 90-100% on the crown and the
    # occiput (truth 100%) and 0% on the bald twin.
    hair_k: float = 3.0
    skin_k: float = 1.5
    hair_layer_mm: float = 3.0
    # A bald patch inside hair (a thinned crown) reads as skin, despite the thick
    # layer the reconstruction bridges it with, where it is an island of the skin's
    # hue of at least patch_min_mm2 ringed by hair and brighter than the face's skin
    # by at most patch_brighter_k spreads (a scalp faces the light; the synthetic
    # thinned crown reads 3.2 spreads brighter than the face).
    patch_min_mm2: float = 100.0
    patch_brighter_k: float = 6.0
    scalp_map_size: int = 512
    scalp_map_max_deg: float = 90.0  # angular radius of the scalp map
    threads: int = 1

    def __post_init__(self) -> None:
        if not 64 <= self.size <= 8192:
            raise ConfigError(f"texture: size must be in [64, 8192], got {self.size}")
        if self.frame_step < 1:
            raise ConfigError("texture: frame_step must be at least 1")
        if self.max_frames < 0:
            raise ConfigError("texture: max_frames must be at least 0 (0: no limit)")
        if not 0.05 <= self.depth_scale <= 1:
            raise ConfigError("texture: depth_scale must be in [0.05, 1]")
        if not 0 <= self.min_cos < 1:
            raise ConfigError("texture: min_cos must be in [0, 1)")
        if self.delight not in ("lambert", "none"):
            raise ConfigError(f"texture: delight must be 'lambert' or 'none', got {self.delight!r}")
        if not 0 <= self.skin_below_mm <= 20:
            raise ConfigError("texture: skin_below_mm must be in [0, 20]")
        if not 0 < self.skin_k < self.hair_k <= 20:
            raise ConfigError("texture: need 0 < skin_k < hair_k <= 20")
        if not 0 < self.hair_layer_mm <= 50:
            raise ConfigError("texture: hair_layer_mm must be in (0, 50]")
        if not 10 <= self.patch_min_mm2 <= 10000:
            raise ConfigError("texture: patch_min_mm2 must be in [10, 10000]")
        if not self.skin_k <= self.patch_brighter_k <= 20:
            raise ConfigError("texture: need skin_k <= patch_brighter_k <= 20")
        if not 0 <= self.onto_g_mm <= 30:
            raise ConfigError("texture: onto_g_mm must be in [0, 30]")
        if not 0 <= self.edge_margin <= 0.1:
            raise ConfigError("texture: edge_margin must be in [0, 0.1]")
        if not 0 <= self.outline_inset_mm <= 15:
            raise ConfigError("texture: outline_inset_mm must be in [0, 15]")
        if not 10 <= self.scalp_map_max_deg <= 120:
            raise ConfigError("texture: scalp_map_max_deg must be in [10, 120]")
