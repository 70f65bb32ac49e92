"""A zone's change in hair coverage between two visits, against the visits' own
noise.

Each visit's coverage of a zone (`headfit.texture.hairmap.zone_coverage`: the hair's
share of the zone's decided area) is a share over that area counted in patches of
`PATCH_MM2` (hair and skin are correlated over millimetres, and the fits register
heads to a few mm: smaller patches are not independent). The change's bound is
twice the standard error of the difference of the two shares, at least
`MIN_BOUND_POINTS`; a change beyond it is reported as one. A zone whose seen share
differs by more than `MAX_SEEN_DIFFERENCE` between the visits compares different
parts of it, and says so (`seen_alike`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from headfit.models.zones import ZONES

PATCH_MM2 = 100.0  # an independent sample of hair or skin
MIN_BOUND_POINTS = 2.0
MAX_SEEN_DIFFERENCE = 0.2


def _standard_error_points(z: dict[str, float | None]) -> float | None:
    """The standard error (points) of a zone's coverage over its decided area."""
    if z.get("hair_pct") is None or not z.get("decided_mm2"):
        return None
    p = float(z["hair_pct"]) / 100.0
    n = max(float(z["decided_mm2"]) / PATCH_MM2, 1.0)
    return 100.0 * float(np.sqrt(p * (1.0 - p) / n))


def coverage_change(
    reference: dict[str, dict[str, float | None]], visit: dict[str, dict[str, float | None]]
) -> dict[str, dict[str, Any]]:
    """Per zone, a later visit's coverage against the reference visit's (both
    `zone_coverage` records): the change (points), its bound, whether it lies
    beyond it, and whether the two visits saw the zone alike."""
    out: dict[str, dict[str, Any]] = {}
    for name in ZONES:
        a, b = reference.get(name) or {}, visit.get(name) or {}
        se_a, se_b = _standard_error_points(a), _standard_error_points(b)
        rec: dict[str, Any] = {
            "reference_pct": a.get("hair_pct"),
            "visit_pct": b.get("hair_pct"),
            "change_points": None,
            "bound_points": None,
            "beyond_bound": False,
        }
        if se_a is not None and se_b is not None:
            change = float(b["hair_pct"]) - float(a["hair_pct"])
            bound = max(MIN_BOUND_POINTS, 2.0 * float(np.hypot(se_a, se_b)))
            rec.update(
                change_points=round(change, 2),
                bound_points=round(bound, 2),
                beyond_bound=bool(abs(change) > bound),
            )
        sa, sb = a.get("seen_share"), b.get("seen_share")
        rec["seen_alike"] = (
            sa is not None and sb is not None and abs(sa - sb) <= MAX_SEEN_DIFFERENCE
        )
        out[name] = rec
    return out
