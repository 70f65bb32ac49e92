# Helpers shared by the rules: configuration, the sample sheet, final targets.
import re
import shlex
from pathlib import Path

from snakemake.utils import validate

from headfit.core.errors import ConfigError
from headfit.capture.samples import load_samples, parse_synth_spec

validate(config, "../schemas/config.schema.yaml")

# headfit checks ids, duplicates and paths with messages that name the line;
# the schema then checks each row's types.
samples = load_samples(config["samples"])
validate(samples, "../schemas/samples.schema.yaml")

RESULTS = config["results"]


wildcard_constraints:
    subject="|".join(map(re.escape, sorted(set(samples["subject"])))),
    video="|".join(map(re.escape, sorted(set(samples["video"])))),


def sample(wildcards):
    """The sample-sheet row of a (subject, video) pair."""
    return samples.loc[(wildcards.subject, wildcards.video)]


def video_input(wildcards):
    return sample(wildcards)["path"]


def per_video(pattern):
    """`pattern` expanded over every (subject, video) of the sample sheet."""
    return [
        pattern.format(results=RESULTS, subject=s, video=v)
        for s, v in zip(samples["subject"], samples["video"])
    ]


def synth_spec(wildcards):
    """seed, session, scalp texture, the sitter's sway and the hair of a `synth` row."""
    spec = parse_synth_spec(sample(wildcards)["synth"])
    return {
        "seed": spec["seed"],
        "session": spec.get("session", 1),
        "scalp": spec.get("scalp", config["synth"]["scalp"]),
        "sway_mm": spec.get("sway_mm", 0.0),
        "sway_deg": spec.get("sway_deg", 0.0),
        "hair": spec.get("hair", config["synth"]["hair"]),
        "hair_colour": spec.get("hair_colour", "dark"),
        "hair_recede_mm": spec.get("hair_recede_mm", config["synth"]["hair_recede_mm"]),
    }


def synth_options(wildcards):
    """`headfit synth`'s options of a `synth` row: its spec, the config's defaults."""
    s = synth_spec(wildcards)
    return (
        f"--seed {s['seed']} --session {s['session']} --scalp {s['scalp']}"
        f" --hair {s['hair']} --hair-colour {s['hair_colour']}"
        f" --sway-mm {s['sway_mm']} --sway-deg {s['sway_deg']}"
        # only when set: the rows without it keep their parameters (no rerun)
        + (f" --hair-recede-mm {s['hair_recede_mm']}" if s["hair_recede_mm"] else "")
    )


# A synth row's video is rendered by the `synth` rule, so its path must be where
# that rule writes.
for _s, _v, _path, _lidar, _spec in zip(
    samples["subject"],
    samples["video"],
    samples["path"],
    samples["lidar"],
    samples["synth"],
):
    _want = f"{RESULTS}/synth/{_s}/{_v}/video.mp4"
    if _spec and _path != _want:
        raise ConfigError(
            f"{config['samples']}: sample {_s}/{_v} is synthetic; its path must be {_want}"
        )
    _want = f"{RESULTS}/synth/{_s}/{_v}/truth/lidar.db3"
    if _spec and _lidar and _lidar != _want:
        raise ConfigError(
            f"{config['samples']}: sample {_s}/{_v} is synthetic; its lidar must be {_want}"
        )


def cli_options(section, exclude=()):
    """`--key-name value` flags for every key of a config section (but `exclude`):
    the options of a headfit stage (the schema fills in the defaults)."""
    import shlex

    def text(value):
        if isinstance(value, (list, tuple)):  # numbers, comma-separated
            return ",".join(map(str, value))
        return str(value)

    return " ".join(
        f"--{key.replace('_', '-')} {shlex.quote(text(value))}"
        for key, value in sorted(config[section].items())
        if key not in exclude
    )


def ground_truth(wildcards):
    """The sample's ground-truth folder, or "" without one."""
    return sample(wildcards)["ground_truth"] or ""


def truth_json(wildcards):
    """truth.json of the sample's ground truth (an input, so synth renders first)."""
    gt = ground_truth(wildcards)
    if not gt:
        return []
    return [
        f"{gt}/truth.json" if Path(gt).name == "truth" else f"{gt}/truth/truth.json"
    ]


def reconstruction(wildcards):
    """`compute` or the `colmap:PATH` / `meshroom:PATH` to import."""
    return sample(wildcards)["reconstruction"] or "compute"


def imports_mesh(wildcards):
    """Whether the sample imports a reconstruction that brings its own mesh."""
    from headfit.recon.importers import has_mesh

    spec = reconstruction(wildcards)
    return spec != "compute" and has_mesh(spec)


VIDEO_DIR = f"{RESULTS}/{{subject}}/{{video}}"


def reference(wildcards):
    """The sample's reference fitted head: a path, `sample:S/V`, or ""."""
    return sample(wildcards)["reference"] or ""


def reference_stage2(wildcards):
    """stage2.json of the reference head (an input, so that sample is fitted first)."""
    ref = reference(wildcards)
    if not ref:
        return []
    if ref.startswith("sample:"):
        s, v = ref[len("sample:") :].split("/")
        return [f"{RESULTS}/{s}/{v}/fit/stage2.json"]
    return [ref if ref.endswith(".json") else f"{ref}/stage2.json"]


def stage2_inputs(wildcards):
    """A reused head needs only the landmarks; a fitted one stage 1 and the sampling."""
    base = {
        "G": f"{RESULTS}/{wildcards.subject}/{wildcards.video}/mesh/G.ply",
        "sfm": f"{RESULTS}/{wildcards.subject}/{wildcards.video}/sfm/summary.json",
        "landmarks": f"{RESULTS}/{wildcards.subject}/{wildcards.video}/landmarks.json",
    }
    if reference(wildcards):
        base["reference"] = reference_stage2(wildcards)
    else:
        d = f"{RESULTS}/{wildcards.subject}/{wildcards.video}"
        base["stage1"] = f"{d}/fit/stage1.json"
        base["allpose"] = f"{d}/fit/allpose.json"
        base["silhouettes"] = f"{d}/silhouettes"
        base["frames"] = f"{d}/frames"
    return base


def stage2_sources(wildcards, input):
    if reference(wildcards):
        return f"--reference {input.reference[0]} --landmarks {input.landmarks}"
    return (
        f"--stage1 {input.stage1} --allpose {input.allpose} --silhouettes {input.silhouettes}"
        f" --frames {input.frames}"
    )


def annotations(wildcards):
    return sample(wildcards)["annotations"] or ""


def masks(wildcards):
    """The sample's folder of reference head masks, or ""."""
    return sample(wildcards).get("masks", "") or ""


def masks_orientation(wildcards):
    """How the sample's masks were drawn: auto, stored or upright."""
    return sample(wildcards).get("masks_orientation", "") or "auto"


def lidar(wildcards):
    """The sample's LiDAR recording, or "" without one."""
    return sample(wildcards)["lidar"] or ""


def lidar_input(wildcards):
    """The recording as an input. A synth row's is written by the synth rule beside
    truth.json (an input already), so it is not listed: it is no declared output."""
    path = lidar(wildcards)
    return [path] if path and not sample(wildcards)["synth"] else []


def synth_lidar_flag(wildcards):
    """`--lidar` when a synth row names a recording for the synth rule to write."""
    return "--lidar" if lidar(wildcards) else ""


# A subject's visits, compared on the scalp map.
def subject_videos(subject):
    """The videos of a subject, in sample-sheet order (the first is the reference)."""
    return [v for s, v in zip(samples["subject"], samples["video"]) if s == subject]


def compared_subjects():
    return [s for s in dict.fromkeys(samples["subject"]) if len(subject_videos(s)) >= 2]


def compare_inputs(wildcards):
    videos = subject_videos(wildcards.subject)
    base = f"{RESULTS}/{wildcards.subject}"
    return {
        "textures": [f"{base}/{v}/texture" for v in videos],
        "metrics": [f"{base}/{v}/eval/metrics.json" for v in videos],
    }


def compare_args(wildcards, input):
    # each visit's textured surface is the one its texture stage wrote
    videos = subject_videos(wildcards.subject)
    return " ".join(
        f"--texture {shlex.quote(t)} --mesh {shlex.quote(os.path.join(t, 'surface.ply'))}"
        f" --metrics {shlex.quote(x)} --label {shlex.quote(v)}"
        for t, x, v in zip(input.textures, input.metrics, videos)
    )
