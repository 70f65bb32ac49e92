"""HDR video (HLG or PQ, 10-bit) to SDR frames, before any stage sees them.

iPhones record HDR (HLG, BT.2020, 10-bit) by default. Shown as SDR without
conversion its frames are flat and its colours off, and every later stage (SIFT, the
landmarks, the texture's colours) would see that. The conversion, per pixel, with the
standards' constants:

1. Y'CbCr to R'G'B': limited or full range from the stream, the BT.2020
   non-constant-luminance matrix (BT.709's where the stream says so); chroma
   upsampled by the decoder (FFmpeg's swscale, through PyAV).
2. To display light in cd/m2 (nits): PQ by its EOTF (SMPTE ST 2084); HLG by its
   inverse OETF and the OOTF of BT.2100 for a 1000-nit display (system gamma 1.2).
3. Tone mapping: luminance relative to HDR reference white (203 nits, BT.2408) is
   kept below `KNEE` and rolled off smoothly to 1 above it; the colour is scaled
   with its luminance, so hues are kept.
4. BT.2020 primaries to BT.709's (linear light), clipped to the SDR gamut, and the
   BT.709 OETF: 8-bit SDR.
"""

from __future__ import annotations

import numpy as np

# FFmpeg's AVColorTransferCharacteristic codes (as PyAV reports color_trc)
TRANSFERS = {16: "pq", 18: "hlg"}
BT709_MATRIX = 1  # AVColorSpace: BT709 (9 and 10 are BT.2020's)
FULL_RANGE = 2  # AVColorRange: JPEG (full)

REFERENCE_WHITE_NITS = 203.0
HLG_PEAK_NITS = 1000.0
HLG_GAMMA = 1.2
KNEE = 0.8  # relative luminance kept as it is below this

# luma coefficients (Kr, Kb)
_KRB = {"bt2020": (0.2627, 0.0593), "bt709": (0.2126, 0.0722)}
# linear BT.2020 RGB to linear BT.709 RGB (BT.2087)
BT2020_TO_BT709 = np.array(
    [
        [1.6605, -0.5876, -0.0728],
        [-0.1246, 1.1329, -0.0083],
        [-0.0182, -0.1006, 1.1187],
    ]
)


def transfer_of(color_trc: int | None) -> str | None:
    """ "hlg", "pq", or None for an SDR transfer."""
    return TRANSFERS.get(int(color_trc)) if color_trc is not None else None


def ycbcr_to_rgb(yuv16: np.ndarray, full_range: bool, matrix: str = "bt2020") -> np.ndarray:
    """(H, W, 3) Y, Cb, Cr at 16 bits (10-bit values scaled by 64, as swscale's
    yuv444p16le) to non-linear R'G'B' in [0, 1], float32."""
    v = yuv16.astype(np.float32) / 64.0  # back to 10-bit code values
    if full_range:
        y = v[..., 0] / 1023.0
        cb, cr = (v[..., 1] - 512.0) / 1023.0, (v[..., 2] - 512.0) / 1023.0
    else:
        y = (v[..., 0] - 64.0) / 876.0
        cb, cr = (v[..., 1] - 512.0) / 896.0, (v[..., 2] - 512.0) / 896.0
    kr, kb = _KRB[matrix]
    kg = 1.0 - kr - kb
    r = y + 2 * (1 - kr) * cr
    b = y + 2 * (1 - kb) * cb
    g = (y - kr * r - kb * b) / kg
    return np.clip(np.stack([r, g, b], -1), 0.0, 1.0)


def pq_to_nits(e: np.ndarray) -> np.ndarray:
    """SMPTE ST 2084 EOTF: signal in [0, 1] to cd/m2."""
    m1, m2 = 2610 / 16384, 2523 / 4096 * 128
    c1, c2, c3 = 3424 / 4096, 2413 / 4096 * 32, 2392 / 4096 * 32
    p = np.power(np.clip(e, 0, 1), 1 / m2)
    return 10000.0 * np.power(np.maximum(p - c1, 0) / (c2 - c3 * p), 1 / m1)


def hlg_to_nits(e: np.ndarray) -> np.ndarray:
    """BT.2100 HLG: signal (H, W, 3) in [0, 1] to display light (cd/m2) on a
    `HLG_PEAK_NITS` display: inverse OETF, then the OOTF on the scene luminance."""
    a, b, c = 0.17883277, 0.28466892, 0.55991073
    e = np.clip(e, 0, 1)
    low = e * e / 3.0
    high = (np.exp((e - c) / a) + b) / 12.0
    scene = np.where(e <= 0.5, low, high)
    kr, kb = _KRB["bt2020"]
    ys = kr * scene[..., 0] + (1 - kr - kb) * scene[..., 1] + kb * scene[..., 2]
    gain = HLG_PEAK_NITS * np.power(np.maximum(ys, 1e-6), HLG_GAMMA - 1.0)
    return scene * gain[..., None]


def roll_off(y: np.ndarray) -> np.ndarray:
    """Relative luminance to [0, 1]: the identity below KNEE, then an exponential
    shoulder with slope 1 at the knee and 1 as its limit."""
    s = 1.0 - KNEE
    return np.where(y <= KNEE, y, KNEE + s * (1.0 - np.exp(-(y - KNEE) / s)))


def bt709_oetf(lin: np.ndarray) -> np.ndarray:
    lin = np.clip(lin, 0, 1)
    return np.where(lin < 0.018, 4.5 * lin, 1.099 * np.power(lin, 0.45) - 0.099)


def to_sdr(rgb_signal: np.ndarray, transfer: str, matrix: str = "bt2020") -> np.ndarray:
    """Non-linear HDR R'G'B' (H, W, 3) in [0, 1] to SDR BT.709 RGB, uint8."""
    if transfer == "pq":
        nits = pq_to_nits(rgb_signal)
    elif transfer == "hlg":
        nits = hlg_to_nits(rgb_signal)
    else:
        raise ValueError(f"not an HDR transfer: {transfer!r}")
    rel = nits / REFERENCE_WHITE_NITS
    kr, kb = _KRB[matrix]
    y = kr * rel[..., 0] + (1 - kr - kb) * rel[..., 1] + kb * rel[..., 2]
    scale = np.where(y > 1e-9, roll_off(y) / np.maximum(y, 1e-9), 1.0)
    lin = rel * scale[..., None]
    if matrix == "bt2020":
        lin = lin @ BT2020_TO_BT709.T
    out = bt709_oetf(lin)
    return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)


def frame_to_sdr_bgr(frame, transfer: str) -> np.ndarray:
    """A decoded PyAV video frame of an HDR stream to an SDR BGR uint8 image."""
    yuv = frame.to_ndarray(format="yuv444p16le")
    # HDR streams are BT.2020 (non-constant or constant luminance, decoded alike)
    # unless they say BT.709
    matrix = "bt709" if int(frame.colorspace or 0) == BT709_MATRIX else "bt2020"
    rgb = ycbcr_to_rgb(yuv, int(frame.color_range or 0) == FULL_RANGE, matrix)
    sdr = to_sdr(rgb, transfer, matrix)
    return np.ascontiguousarray(sdr[..., ::-1])
