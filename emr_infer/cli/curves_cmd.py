"""``emr curves``: plot the loss terms of training logs as a PNG (torch-free).

Reads one or more ``train_log.jsonl`` files, concatenated in the given order (a stage-2 run
after its stage-1 run), draws the chosen terms with :func:`emr_infer.report.curves.draw_curves`,
writes the PNG atomically and prints, per term, the points and the first and last
moving-average values.
"""

from __future__ import annotations

from pathlib import Path

import click
from rich.console import Console
from rich.table import Table


def _terms(text: str) -> list[str]:
    """Parse a comma-separated term list."""
    return [t.strip() for t in text.split(",") if t.strip()]


def _table(rows: list[tuple[str, int, float, float]], window: int) -> Table:
    """Per term: points and the first and last moving-average values."""
    table = Table(title="emr curves")
    for name, justify in (("term", "left"), ("points", "right"), (f"first (mean of {window})", "right"),
                          (f"last (mean of {window})", "right")):
        table.add_column(name, justify=justify, no_wrap=True)
    for term, points, first, last in rows:
        table.add_row(term, str(points), f"{first:.4g}", f"{last:.4g}")
    return table


@click.command("curves")
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path), metavar="LOG [LOG ...]")
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="PNG file to write.")
@click.option("--terms", default=None,
              help="Comma-separated loss terms, e.g. loss,d,p (default: those of loss,d,p,g,c,m present).")
@click.option("--window", type=click.IntRange(min=1), default=25, show_default=True,
              help="Moving-average window, in logged points.")
@click.option("--size", default="960x540", show_default=True, help="WxH of the image in pixels.")
def curves(logs: tuple[Path, ...], output: Path, terms: str | None, window: int, size: str) -> None:
    """Plot the loss terms of training logs (train_log.jsonl or .jsonl.gz; several are
    concatenated in order)."""
    from emr_infer.report.bench import parse_size
    from emr_infer.report.curves import default_terms, draw_curves, read_curves, summarize, write_curves_png

    data = read_curves(logs)
    chosen = default_terms(data) if terms is None else _terms(terms)
    rows = summarize(data, chosen, window)
    image = draw_curves(data, chosen, size=parse_size(size), window=window)
    write_curves_png(output, image)
    Console().print(_table(rows, window))
    click.echo(f"emr: curves of {len(chosen)} terms written to {output}")
