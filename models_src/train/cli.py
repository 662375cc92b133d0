"""``emr train``: self-supervised training of an EMR-MSF model (needs the ``[train]`` extra).

Parses the options into a :class:`models_src.train.config.TrainConfig` and calls
:func:`models_src.train.trainer.train`; no maths here. This module imports only click and the
standard library at the top, so ``emr --help`` works without torch; torch is imported inside
the command, and its absence is reported as one line.

Examples::

    emr train --config compact --data RAW_ROOT --out runs/compact
    emr train --config paper --data KITTI_RAW --split kitti_train.txt --val-data KITTI_2015 --out runs/paper
    emr train --out runs/compact --resume
    torchrun --nproc-per-node 4 -m emr_infer.cli train --config paper --data KITTI_RAW --out runs/p
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import click

from emr_infer.errors import EmrError

#: Training recipes: what stage 2 computes. ``paper``: the paper's form (N = 12 unless
#: --iters says otherwise; L_d on the depth network's raw path too). ``fast``: N = 4 in
#: training (RAFT-style: fewer iterations than at test) and the distilled depth path alone in
#: stage 2 (MODEL.md: which trained the bundled model, and the equal-time comparison).
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {"iters": None, "loss": {}},
    "fast": {"iters": 4, "loss": {"stage2_teacher": False}},
}
#: Options a resumed run may set (everything else comes from the checkpoint).
RESUME_OPTIONS = {"out", "resume", "max_steps", "quiet"}
ABLATIONS = ("emr", "mrl", "gd", "ivs")


def _require_torch() -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise EmrError("emr train needs torch: pip install 'emr[train]'") from None


def parse_epochs(text: str, stages: tuple[int, ...]) -> tuple[int, int] | None:
    """``"N"`` (every selected stage) or ``"N1,N2"`` (stage 1, stage 2) -> per-stage epochs."""
    parts = [p.strip() for p in text.split(",")]
    if not all(p.isdigit() for p in parts) or len(parts) not in (1, 2):
        raise EmrError(f"--epochs expects N or N1,N2 (non-negative integers); got {text!r}")
    if len(parts) == 2:
        return int(parts[0]), int(parts[1])
    return int(parts[0]) if 1 in stages else 0, int(parts[0]) if 2 in stages else 0


def parse_size(text: str, option: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H) positive integers."""
    width, sep, height = text.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit() and int(width) > 0 and int(height) > 0):
        raise EmrError(f"{option} expects WxH (e.g. 640x192); got {text!r}")
    return int(width), int(height)


def build_config(options: dict[str, Any]):
    """The :class:`TrainConfig` of the command-line options (torch must be importable)."""
    from emr_infer.cli.infer_cmd import parse_intrinsics
    from models_src.train.config import train_preset

    base = train_preset(options["config"])
    stages = {"1": (1,), "2": (2,), "both": (1, 2)}[options["stage"]]
    schedule = dataclasses.replace(base.schedule, stages=stages)
    for key in ("batch_size", "max_steps", "lr"):
        if options[key] is not None:
            schedule = dataclasses.replace(schedule, **{key: options[key]})
    if options["epochs"]:
        schedule = dataclasses.replace(schedule, stage_epochs=parse_epochs(options["epochs"], stages))
    intrinsics = options["real_intrinsics"]
    data = dataclasses.replace(
        base.data, raw_root=options["data"], split=options["split"],
        real_frames=tuple(options["real_frames"]), val_root=options["val_data"],
        real_intrinsics=tuple(parse_intrinsics(intrinsics).as_array().tolist()) if intrinsics else None)
    if options["workers"] is not None:
        data = dataclasses.replace(data, workers=options["workers"])
    sizes = {field: parse_size(options[key], f"--{key}")
             for key, field in (("resize", "resize_wh"), ("crop", "crop_wh")) if options[key]}
    data = dataclasses.replace(data, **sizes)
    loss = dataclasses.replace(base.loss, **{k: False for k in ABLATIONS if options[f"no_{k}"]})
    recipe = RECIPES[options["recipe"]]
    loss = dataclasses.replace(loss, **recipe["loss"])
    if options["iters"] is None:
        options = {**options, "iters": recipe["iters"]}
    if options["alpha"] is not None:
        loss = dataclasses.replace(loss, alpha=options["alpha"])
    fields = {k: options[k] for k in ("iters", "seed", "log_every", "checkpoint_every")
              if options[k] is not None}
    return dataclasses.replace(base, data=data, schedule=schedule, loss=loss, **fields)


def _check_out(out: Path, resume: bool, ctx: click.Context) -> None:
    """Refuse a non-empty ``--out`` without ``--resume``, and config options with it.

    Under torchrun only rank 0 looks at ``--out``: the other ranks may start after it has
    opened the log there.
    """
    if resume:
        given = sorted(name for name in ctx.params
                       if ctx.get_parameter_source(name) == click.core.ParameterSource.COMMANDLINE
                       and name not in RESUME_OPTIONS)
        if given:
            raise EmrError(f"--resume continues the stored config; it cannot change {given} "
                           f"(only --max-steps)")
        return
    occupied = out.exists() and (not out.is_dir() or any(out.iterdir()))
    if occupied and int(os.environ.get("RANK", "0")) == 0:
        raise EmrError(f"--out {out} is not empty; use --resume to continue it or pick a new folder")


@click.command("train")
@click.option("--config", "config", type=click.Choice(["compact", "paper"]), default="compact",
              show_default=True, help="Model and training preset.")
@click.option("--data", type=click.Path(), help="KITTI raw (or `emr synth raw`) root.")
@click.option("--split", type=click.Path(), help="Raw-frame split list (default: every frame of --data).")
@click.option("--real-frames", multiple=True, type=click.Path(),
              help="Folder of consecutive monocular frames (repeatable; no stereo loss).")
@click.option("--real-intrinsics", help="fx,fy,cx,cy of the --real-frames at their size.")
@click.option("--val-data", type=click.Path(), help="KITTI Scene Flow 2015 style root validated every epoch.")
@click.option("--resize", help="WxH the frames are resized to (paper 800x240, compact 400x120).")
@click.option("--crop", help="WxH crop the network sees, multiples of 8 (paper 640x192, compact 320x96).")
@click.option("--stage", type=click.Choice(["1", "2", "both"]), default="both", show_default=True,
              help="1: depth network alone; 2: everything (L_total).")
@click.option("--epochs", help="Epochs: N for every selected stage, or N1,N2 (paper: 20,30).")
@click.option("--max-steps", type=click.IntRange(min=1), help="Stop after this many steps in total.")
@click.option("--batch-size", type=click.IntRange(min=1), help="Samples per step per process.")
@click.option("--iters", type=click.IntRange(min=1), help="Refinement iterations N (default 12).")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), help="Base learning rate (1e-4).")
@click.option("--alpha", type=click.FloatRange(0, 1), help="SSIM weight of pe (paper: 0.15).")
@click.option("--recipe", type=click.Choice(sorted(RECIPES)), default="paper", show_default=True,
              help="paper: the paper's stage 2; fast: N = 4 and no raw depth path in stage 2 "
                   "(an explicit --iters wins).")
@click.option("--no-emr", is_flag=True, help="Ablation: drop L_p_ego, L_c and L_m.")
@click.option("--no-mrl", is_flag=True, help="Ablation: drop the mask regularisation L_m.")
@click.option("--no-gd", is_flag=True, help="Ablation: no gradient detachment.")
@click.option("--no-ivs", is_flag=True, help="Ablation: warp within the crop only.")
@click.option("--workers", type=click.IntRange(min=0), help="Data-loading processes per rank.")
@click.option("--seed", type=int, help="Seed of weights, order and augmentation (0).")
@click.option("--log-every", type=click.IntRange(min=1), help="Log every N steps (1).")
@click.option("--checkpoint-every", type=click.IntRange(min=1), help="Write last.pt every N steps (500).")
@click.option("--init", type=click.Path(), help="Start from this checkpoint's weights (e.g. stage 1's final.pt).")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Run folder.")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last.pt.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.pass_context
def train_cmd(ctx: click.Context, **options: Any) -> None:
    """Train EMR-MSF without labels (stereo + temporal self-supervision)."""
    _require_torch()
    out, resume = options["out"], options["resume"]
    _check_out(out, resume, ctx)
    from models_src.train.trainer import train

    config = None
    if not resume:
        try:
            config = build_config(options)
        except ValueError as err:
            raise EmrError(f"invalid training options: {err}") from None
    result = train(config, out, resume=resume, init=options["init"],
                   max_steps=options["max_steps"] if resume else None,
                   progress=not options["quiet"])
    loss = result.last_record.get("loss")
    summary = f", last loss {loss:.4f}" if loss is not None else ""
    click.echo(f"trained {result.steps} steps{summary}; final checkpoint {result.final}")
