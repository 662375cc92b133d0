"""``emr export``: a checkpoint (or a randomly initialised preset) to one ONNX file.

Torch is imported inside the command only, so ``emr --help`` and the runtime commands work
without it; when it is missing the command says how to install the ``[train]`` extra.
"""

from __future__ import annotations

import click

from emr_infer.errors import EmrError

INSTALL_HINT = "pip install 'emr[train]'"
#: Largest side of an export's input and most unrolled iterations (the graph grows with both).
MAX_SIDE = 4096
MAX_ITERS = 100


def parse_size(_ctx: click.Context | None, _param: click.Parameter | None,
               value: str) -> tuple[int, int]:
    """``"640x192"`` -> ``(640, 192)`` (W x H), each side from 8 to :data:`MAX_SIDE`."""
    try:
        width, height = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 640x192, got {value!r}") from None
    if not (8 <= width <= MAX_SIDE and 8 <= height <= MAX_SIDE):
        raise click.BadParameter(f"each side of WIDTHxHEIGHT must be 8 to {MAX_SIDE} pixels, got {value!r}")
    return width, height


def _require_torch() -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise EmrError(f"emr export needs torch, which is not installed; install the training "
                       f"extra: {INSTALL_HINT}") from None


def _source(checkpoint: str | None, preset: str | None, random_init: bool, seed: int):
    """The model (or checkpoint path) to export and a label for it."""
    if checkpoint and (preset or random_init):
        raise EmrError("give either --checkpoint or --config with --random-init, not both")
    if checkpoint:
        return checkpoint, f"checkpoint {checkpoint}"
    if not (preset and random_init):
        raise EmrError("nothing to export: give --checkpoint CKPT, or --config compact|paper "
                       "--random-init (a config alone has no weights)")
    import torch

    from models_src.build import build_model
    from models_src.config import preset as preset_config

    torch.manual_seed(seed)
    label = f"randomly initialised {preset} model (seed {seed}, untrained)"
    return build_model(preset_config(preset)), label


def _mib(size: int) -> str:
    return f"{size / 2**20:.1f} MiB"


def _print_result(result) -> None:
    """Size, node count and time of an ExportResult, its training label and precision check."""
    from export.metadata import is_untrained
    from export.onnx_export import describe

    click.echo(f"wrote {result.path}: {_mib(result.size_bytes)}, {result.node_count} nodes, "
               f"{result.precision}, {result.seconds:.1f} s")
    if is_untrained(describe(result.path)):
        click.echo("labelled untrained: random weights, the outputs are not meaningful")
    report = result.precision_report
    if report is not None:
        click.echo(f"{report.precision} vs fp32 on {report.pairs} synthetic pairs: "
                   f"{_mib(report.size_bytes)} (fp32 {_mib(report.fp32_size_bytes)}), flow EPE "
                   f"change {report.flow_epe_px:.3g} px, depth abs. rel. change "
                   f"{report.depth_abs_rel:.3g}")
        for name, value in report.rel_l2.items():
            click.echo(f"  rel. L2 {name:<13} {value:.3g}")
    if result.preoptimised_change is not None:
        worst = max(result.preoptimised_change.values())
        click.echo(f"pre-optimised at onnxruntime's basic level: largest rel. L2 change of an "
                   f"output against the plain graph {worst:.3g}")


@click.command("export")
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
              help="Checkpoint written by training (weights + config + training record).")
@click.option("--config", "preset", type=click.Choice(["compact", "paper"]), default=None,
              help="Preset to build instead of a checkpoint (needs --random-init).")
@click.option("--random-init", is_flag=True,
              help="Export random weights (testing the machinery; the file is labelled untrained).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of --random-init.")
@click.option("--iters", type=click.IntRange(min=1, max=MAX_ITERS), default=12, show_default=True,
              help="Refinement iterations unrolled into the graph.")
@click.option("--size", "size_wh", default="640x192", show_default=True, callback=parse_size,
              help="Fixed model input size WIDTHxHEIGHT (multiples of 8).")
@click.option("--fp16", is_flag=True,
              help="fp16 convolutions (geometry, correlation and sampling stay fp32).")
@click.option("--int8", is_flag=True,
              help="Static int8 quantisation of the convolutions (synthetic calibration).")
@click.option("--preoptimise", is_flag=True,
              help="Ship onnxruntime's basic-level rewrite of the fp32 graph (standard ONNX, "
                   "about half the nodes, a shorter first session), checked against the plain one.")
@click.option("--opset", type=click.IntRange(min=16), default=17, show_default=True, help="ONNX opset.")
@click.option("--out", "-o", "out_path", type=click.Path(dir_okay=False), required=True,
              help="ONNX file to write (atomically).")
def export_cmd(checkpoint, preset, random_init, seed, iters, size_wh, fp16, int8, preoptimise,
               opset, out_path) -> None:
    """Export a model to ONNX with ITERS unrolled iterations at a fixed size."""
    if fp16 and int8:
        raise EmrError("--fp16 and --int8 exclude each other")
    _require_torch()
    from export.onnx_export import export_model

    source, label = _source(checkpoint, preset, random_init, seed)
    precision = "fp16" if fp16 else "int8" if int8 else "fp32"
    click.echo(f"exporting {label}: N = {iters}, {size_wh[0]}x{size_wh[1]}, opset {opset}, "
               f"{precision}{', pre-optimised' if preoptimise else ''}")
    _print_result(export_model(source, out_path, iters=iters, size_wh=size_wh, opset=opset,
                               precision=precision, preoptimised=preoptimise))


if __name__ == "__main__":  # a source checkout without an install (no entry point)
    from emr_infer.cli import standalone

    standalone(export_cmd)
