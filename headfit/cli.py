"""The `headfit` command: one subcommand per pipeline stage.

Library code raises; only this module turns a `HeadfitError` into a one-line
message on stderr and a non-zero exit status (2). Unexpected exceptions keep their
traceback (exit 1), which the Snakemake rule's log records.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from headfit import __version__
from headfit.errors import HeadfitError
from headfit.log import configure, get_logger

log = get_logger()


def _set_threads(n: int) -> None:
    """Pass the rule's thread budget to the libraries that would otherwise take all cores."""
    import cv2

    cv2.setNumThreads(max(1, n))


def cmd_frames(args: argparse.Namespace) -> None:
    from headfit.frames import FramesConfig, run

    _set_threads(args.threads)
    cfg = FramesConfig(
        n_frames=args.n_frames,
        min_frames=args.min_frames,
        max_side=args.max_side,
        jpeg_quality=args.jpeg_quality,
        allow_truncated=args.allow_truncated,
    )
    run(args.input, args.out_dir, cfg)


def cmd_samples(args: argparse.Namespace) -> None:
    from headfit.samples import load_samples

    df = load_samples(args.sheet, base=args.base)
    print(f"{args.sheet}: {len(df)} samples, {df['subject'].nunique()} subjects: OK")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("-v", "--verbose", action="count", default=0, help="debug logging")
    p.add_argument("--log", type=Path, default=None, help="also log to this file")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="headfit", description="Full-head morphable model fitting from one video."
    )
    parser.add_argument("--version", action="version", version=f"headfit {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("frames", help="sample N upright frames from a video or image folder")
    _add_common(p)
    p.add_argument("--input", type=Path, required=True, help="video file or image folder")
    p.add_argument("--out-dir", type=Path, required=True, help="writes frames/ and frames.json")
    p.add_argument("--n-frames", type=int, default=250)
    p.add_argument("--min-frames", type=int, default=30)
    p.add_argument("--max-side", type=int, default=0, help="longest side in px (0: keep)")
    p.add_argument("--jpeg-quality", type=int, default=95)
    p.add_argument("--allow-truncated", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.set_defaults(func=cmd_frames)

    p = sub.add_parser("samples", help="check a sample sheet")
    _add_common(p)
    p.add_argument("sheet", type=Path)
    p.add_argument("--base", type=Path, default=None, help="folder relative paths start from")
    p.set_defaults(func=cmd_samples)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure(args.verbose, args.log)
    func: Callable[[argparse.Namespace], object] = args.func
    try:
        func(args)
    except HeadfitError as exc:
        log.debug("failed", exc_info=True)
        print(f"headfit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def print_json(record: object) -> None:
    print(json.dumps(record, indent=2, sort_keys=True))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
