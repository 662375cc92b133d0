"""The ``emr`` command line: a thin layer over the library (parse, call, print).

Subcommands load lazily, so ``emr --help`` and the torch-free commands never import torch
or a model. Errors a user can cause (:class:`emr_infer.errors.EmrError`) end in one line on
stderr and exit code 2; Ctrl-C ends in ``emr: interrupted`` and exit code 130 (128 + SIGINT),
SIGTERM in ``emr: terminated`` and exit code 143 (128 + SIGTERM). Both unwind the command like
an exception, so its work folders are removed on the way out and nothing partial is left.
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading

import click

from emr_infer.errors import EmrError

#: name -> "module:attribute" of each subcommand (a click command or group).
SUBCOMMANDS: dict[str, str] = {
    "eval": "emr_infer.cli.eval_cmd:eval_group",
    "synth": "emr_infer.cli.synth_cmd:synth_group",
    "infer": "emr_infer.cli.infer_cmd:infer",
    "odometry": "emr_infer.cli.odometry_cmd:odometry",
    "bench": "emr_infer.cli.bench_cmd:bench",
    "card": "emr_infer.cli.card_cmd:card",
    "curves": "emr_infer.cli.curves_cmd:curves",
    # These need the [train] extra; their modules import torch only when run (train-bench
    # only in its worker subprocesses).
    "train": "models_src.train.cli:train_cmd",
    "train-bench": "models_src.train.bench_cli:train_bench_cmd",
    "export": "export.cli:export_cmd",
}


class Terminated(BaseException):
    """SIGTERM arrived: raised in the main thread, it unwinds the command as Ctrl-C does."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


class LazyGroup(click.Group):
    """A click group whose subcommands are imported only when used."""

    def __init__(self, *args, lazy: dict[str, str], **kwargs):
        super().__init__(*args, **kwargs)
        self._lazy = lazy

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self._lazy))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in self._lazy:
            module_name, attr = self._lazy[name].split(":")
            return getattr(importlib.import_module(module_name), attr)
        return super().get_command(ctx, name)

    def invoke(self, ctx: click.Context):
        main_thread = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
        try:
            return super().invoke(ctx)
        except EmrError as err:
            click.echo(f"emr: error: {err}", err=True)
            sys.exit(err.exit_code)
        except KeyboardInterrupt:  # Ctrl-C, also while a subcommand is importing its modules
            click.echo("emr: interrupted", err=True)
            sys.exit(130)
        except Terminated:
            click.echo("emr: terminated", err=True)
            sys.exit(143)
        finally:
            if main_thread:
                signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


@click.group(cls=LazyGroup, lazy=SUBCOMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="emr")
def main() -> None:
    """emr: self-supervised monocular scene flow (EMR-MSF)."""
