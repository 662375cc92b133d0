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

#: name -> "module:attribute" of each torch-free subcommand (a click command or group).
SUBCOMMANDS: dict[str, str] = {
    "eval": "emr_infer.cli.eval_cmd:eval_group",
    "synth": "emr_infer.cli.synth_cmd:synth_group",
    "infer": "emr_infer.cli.infer_cmd:infer",
    "odometry": "emr_infer.cli.odometry_cmd:odometry",
    "bench": "emr_infer.cli.bench_cmd:bench",
    "card": "emr_infer.cli.card_cmd:card",
    "curves": "emr_infer.cli.curves_cmd:curves",
}

#: Entry-point group through which the floors above this package (``models_src``: ``train``,
#: ``train-bench``; ``export``: ``export``) add their commands; pyproject.toml declares them,
#: so this package never names, let alone imports, the torch side.
PLUGIN_GROUP = "emr.commands"
CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"]}


def plugin_commands() -> dict[str, str]:
    """name -> "module:attribute" of the installed commands of :data:`PLUGIN_GROUP`."""
    from importlib.metadata import entry_points

    return {point.name: point.value for point in entry_points(group=PLUGIN_GROUP)}


class Terminated(BaseException):
    """SIGTERM arrived: raised in the main thread, it unwinds the command as Ctrl-C does."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


class LazyGroup(click.Group):
    """A click group whose subcommands are imported only when used.

    Args:
        lazy: name -> "module:attribute" of its subcommands.
        plugins: also the commands of :data:`PLUGIN_GROUP` (looked up when first needed).
    """

    def __init__(self, *args, lazy: dict[str, str], plugins: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self._lazy = lazy
        self._plugins = plugins
        self._found: dict[str, str] | None = None  # the entry points, read once

    def _table(self) -> dict[str, str]:
        if not self._plugins:
            return self._lazy
        if self._found is None:
            self._found = plugin_commands()
        return {**self._found, **self._lazy}

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self._table()))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        table = self._table()
        if name in table:
            module_name, attr = table[name].split(":")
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


@click.group(cls=LazyGroup, lazy=SUBCOMMANDS, plugins=True, context_settings=CONTEXT_SETTINGS)
@click.version_option(package_name="emr")
def main() -> None:
    """emr: self-supervised monocular scene flow (EMR-MSF)."""


def standalone(command: click.Command) -> None:
    """Run ``command`` as ``emr NAME`` runs it (the same one-line errors, signals and exit
    codes), for ``python -m`` from a source checkout, where no entry point is installed."""
    group = LazyGroup(name="emr", lazy={}, commands={command.name: command},
                      context_settings=CONTEXT_SETTINGS)
    group.main(args=[command.name, *sys.argv[1:]], prog_name="emr")
