"""The synthesiser's settings (config section `synth`, CLI `headfit synth`)."""

from __future__ import annotations

from dataclasses import dataclass

from headfit.core.errors import ConfigError

FILL = 0.35  # share of the directional light that comes from the camera side


SCALPS = ("textured", "bald_skin")


# Bald skin above the ears: low contrast at a fine scale (follicles, faint mottling)
# and a sheen (sebum): a Blinn-Phong highlight of this strength and exponent.
BALD_CONTRAST = 0.035


SHEEN = (0.12, 24.0)
HAIR_STYLES = ("crop", "short", "voluminous", "bun", "receding", "thin_crown")
HAIR_COLOURS = ("dark", "fair", "black")
HAIRS = ("bald", *HAIR_STYLES)


@dataclass(frozen=True)
class SynthConfig:
    seed: int = 1  # the subject (shape, deformation, appearance)
    session: int = 1  # the capture (trajectory, lighting, exposure)
    model: str = "open"
    n_frames: int = 250
    width: int = 1920
    height: int = 1080
    fps: float = 30.0
    hfov_deg: float = 65.0  # phone main camera in landscape
    azimuth_span_deg: float = 360.0
    elevation_mean_deg: float = 4.0
    elevation_amp_deg: float = 12.0  # elevation varies within mean +- amp (25 degrees)
    distance_mm: tuple[float, float] = (400.0, 700.0)
    out_of_span_mm: float = 3.0  # RMS of the smooth displacement (0: in the model span)
    # bald, or a hair style with volume (headfit.synth.hair: crop, short, voluminous,
    # bun, receding, thin_crown) of a colour (dark, fair, black)
    hair: str = "bald"
    hair_colour: str = "dark"
    # a receded hairline: the hair within this many mm of the front hairline (the
    # front and the temples) taken off (0: none)
    hair_recede_mm: float = 0.0
    # "textured": the face's fine skin texture all over; "bald_skin": the scalp above
    # the ears has low contrast (a sixth of the face's) and a sheen (docs/limits.md)
    scalp: str = "textured"
    shape_sd: float = 1.0
    motion_blur: bool = False
    noise_sd: float = 0.0  # sensor noise, in 8-bit levels
    exposure_drift: float = 0.0  # peak relative change of exposure over the video
    crf: int = 18
    workers: int = 2  # rendering processes
    lidar: bool = False  # also write truth/lidar.db3, a RealSense-style recording
    lidar_frames: int = 30
    lesion_mm: float = 0.0  # radius of a painted lesion at the back of the crown (0: none)
    # the share of the frames spent on a pass over the top of the head after the
    # orbit (docs/capturing.md): the camera rises to `top_elevation_deg` and circles
    # the head looking down at it (0: the eye-level orbit alone)
    top_pass: float = 0.0
    top_elevation_deg: float = 60.0
    # a sitter who sways: the head and torso drift relative to the room by up to
    # `sway_mm` (the head's centre from its mean position) and `sway_deg` (0: still)
    sway_mm: float = 0.0
    sway_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.n_frames < 2 or self.width < 64 or self.height < 64:
            raise ConfigError("synth: need at least 2 frames of at least 64x64 pixels")
        if self.hair not in HAIRS:
            raise ConfigError(f"synth: hair must be one of {', '.join(HAIRS)}, got {self.hair!r}")
        if self.hair_colour not in HAIR_COLOURS:
            raise ConfigError(
                f"synth: hair_colour must be one of {', '.join(HAIR_COLOURS)}, "
                f"got {self.hair_colour!r}"
            )
        if not 0 <= self.hair_recede_mm <= 40:
            raise ConfigError("synth: hair_recede_mm must be in [0, 40]")
        if self.hair_recede_mm > 0 and self.hair == "bald":
            raise ConfigError("synth: hair_recede_mm needs a hair style, not 'bald'")
        if self.scalp not in SCALPS:
            raise ConfigError(f"synth: scalp must be one of {SCALPS}, got {self.scalp!r}")
        if self.scalp == "bald_skin" and self.hair != "bald":
            raise ConfigError("synth: scalp 'bald_skin' needs hair 'bald'")
        if not 0 < self.azimuth_span_deg <= 360:
            raise ConfigError("synth: azimuth_span_deg must be in (0, 360]")
        if not 0 <= self.lesion_mm <= 40:
            raise ConfigError(f"synth: lesion_mm must be in [0, 40], got {self.lesion_mm}")
        if not 0 <= self.top_pass <= 0.5:
            raise ConfigError(f"synth: top_pass must be in [0, 0.5], got {self.top_pass}")
        if not 0 <= self.sway_mm <= 50 or not 0 <= self.sway_deg <= 15:
            raise ConfigError(
                f"synth: sway_mm must be in [0, 50] and sway_deg in [0, 15], got "
                f"{self.sway_mm} and {self.sway_deg}"
            )
        if not 30 <= self.top_elevation_deg <= 80:
            raise ConfigError(
                f"synth: top_elevation_deg must be in [30, 80], got {self.top_elevation_deg}"
            )
