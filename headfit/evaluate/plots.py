"""`headfit plots`: the report's pictures of one video (matplotlib, no display).

- `residuals.png`: reprojection RMS (px) per iteration of stage 1 and stage 2
  (landmarks and scalp features apart).
- `chamfer.png`: S_mean, S_front and S_final side by side: scalp Chamfer distance
  to G (mm, head width 160 mm) and, with ground truth, to the true surface (mm).
"""

from __future__ import annotations

from pathlib import Path

from headfit.core import atomic
from headfit.core.errors import InputError
from headfit.core.log import get_logger

log = get_logger()
MESHES = ("S_mean", "S_front", "S_final")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on a cluster node
    import matplotlib.pyplot as plt

    return plt


def residuals_plot(stages: dict[str, dict], out: Path, title: str) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(stages), figsize=(4.2 * len(stages), 3.2), squeeze=False)
    for ax, (name, rec) in zip(axes[0], stages.items(), strict=True):
        rows = rec["residuals"]
        it = [r["iteration"] for r in rows]
        for key, label in (("landmarks_rms_px", "landmarks"), ("scalp_rms_px", "scalp features")):
            vals = [r.get(key) for r in rows]
            if any(v is not None for v in vals):
                ax.plot(it, [float("nan") if v is None else v for v in vals], "o-", label=label)
        if "chosen_iteration" in rec:  # the iterate stage 2 kept
            ax.axvline(rec["chosen_iteration"], color="0.5", ls="--", lw=1, label="kept")
        ax.set_xlabel("iteration")
        ax.set_ylabel("reprojection RMS (px)")
        ax.set_title(name)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, out)


def chamfer_plot(metrics: dict, out: Path, title: str) -> None:
    plt = _pyplot()
    meshes = [m for m in MESHES if m in metrics["meshes"]]
    series = [("to G (mm, width 160 mm)", [metrics["meshes"][m]["chamfer_G_mm"] for m in meshes])]
    if all("truth" in metrics["meshes"][m] for m in meshes):
        series.append(
            (
                "to the true surface (mm)",
                [metrics["meshes"][m]["truth"]["scalp_surface_mm"] for m in meshes],
            )
        )
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    width = 0.8 / len(series)
    for i, (label, vals) in enumerate(series):
        xs = [j + (i - (len(series) - 1) / 2) * width for j in range(len(meshes))]
        bars = ax.bar(xs, vals, width, label=label)
        ax.bar_label(bars, fmt="%.2f", fontsize=7)
    ax.set_xticks(range(len(meshes)), meshes)
    ax.set_ylabel("scalp Chamfer distance (mm)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out)


def _save(fig, out: Path) -> None:
    with atomic.atomic_file(out, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": None})
    _pyplot().close(fig)


def run(
    fit_dir: Path | str, metrics_path: Path | str, out_dir: Path | str, title: str = ""
) -> None:
    fit_dir, out_dir = Path(fit_dir), Path(out_dir)
    stages = {}
    for name, label in (("stage1.json", "stage 1 (frontal landmarks)"), ("stage2.json", "stage 2")):
        if (fit_dir / name).is_file():
            stages[label] = atomic.read_json(fit_dir / name)
    if not stages:
        raise InputError(fit_dir, "no stage1.json or stage2.json to plot")
    metrics = atomic.read_json(metrics_path)
    with atomic.atomic_dir(out_dir) as tmp:
        residuals_plot(stages, tmp / "residuals.png", title)
        chamfer_plot(metrics, tmp / "chamfer.png", title)
    log.info("plots: %s", out_dir)
