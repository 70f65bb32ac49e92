"""The frames stage's options (config section `frames`): one dataclass, whose
defaults the schema's section and the CLI's options take."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from headfit.core.errors import ConfigError


@dataclass(frozen=True)
class FramesConfig:
    """Parameters of the frames stage (config key `frames`)."""

    n_frames: int = 250  # frames to sample uniformly over the video
    min_frames: int = 30  # fewer decodable frames than this is an error
    # the same for a folder of photos: each is a view of its own, and a set of 20
    # around a head is a capture (one every 30 degrees is the least that closes
    # the orbit)
    min_photos: int = 12
    max_side: int = 0  # resize so the longest side is at most this (0: keep size)
    # a photo's long side above this is read reduced to it even when max_side is 0:
    # a 200 MP phone photo (16320 px) would cost every later stage minutes and GBs
    max_photo_side: int = 4096
    jpeg_quality: int = 95
    # A video whose decoder stops well before its container's frame count is corrupt
    # or truncated: an error unless allowed, then the decodable part is used.
    allow_truncated: bool = False

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ConfigError(f"frames.n_frames must be at least 1, got {self.n_frames}")
        if min(self.min_frames, self.min_photos) < 1:
            raise ConfigError(
                "frames.min_frames and frames.min_photos must be at least 1, got "
                f"{self.min_frames} and {self.min_photos}"
            )
        if self.max_side < 0:
            raise ConfigError(f"frames.max_side must be 0 (keep) or positive, got {self.max_side}")
        if self.max_photo_side < 0:
            raise ConfigError(
                f"frames.max_photo_side must be 0 (keep) or positive, got {self.max_photo_side}"
            )
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"frames.jpeg_quality must be in 1..100, got {self.jpeg_quality}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FramesConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"frames: unknown keys {sorted(unknown)}")
        return cls(**d)
