"""The ``urbannav`` console script: one typer subcommand per pipeline stage.

Each stage lives in ``urbannav_cli/<stage>/cli.py`` and exposes either ``command`` (a plain
function, registered under the stage name) or ``app`` (a typer group). Stages whose module does
not exist yet are absent from the CLI, never stubbed.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys

import typer

from .common.errors import UrbannavError

app = typer.Typer(
    help="urbannav: UAV navigation in a 3D turbulent urban flow (simulate → convert → decompose → "
    "index → train / zermelo → evaluate → report).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

# (subcommand name, module). Order = order of data flow; shown in --help in this order.
STAGES = [
    ("simulate", "urbannav_cli.simulate.cli"),
    ("convert", "urbannav_cli.grid.cli"),
    ("decompose", "urbannav_cli.blocks.cli_decompose"),
    ("index", "urbannav_cli.blocks.cli_index"),
    ("flow", "urbannav_cli.flow.cli"),
    ("env", "urbannav_cli.env.cli"),
    ("train", "urbannav_cli.agents.cli"),
    ("zermelo", "urbannav_cli.zermelo.cli"),
    ("evaluate", "urbannav_cli.evaluate.cli"),
    ("report", "urbannav_cli.report.cli"),
    ("data", "urbannav_cli.data.cli"),
]


def _register() -> None:
    for name, module_name in STAGES:
        try:
            found = importlib.util.find_spec(module_name) is not None
        except ModuleNotFoundError:  # parent package absent
            found = False
        if not found:
            continue
        module = importlib.import_module(module_name)
        if hasattr(module, "app"):
            app.add_typer(module.app, name=name)
        else:
            app.command(name)(module.command)


_register()


def main() -> None:
    """Entry point: run the app; :class:`UrbannavError` becomes ``error: ...`` and exit code 1."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        app()
    except UrbannavError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
