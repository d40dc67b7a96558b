"""The ``urbannav`` console script: one typer subcommand per pipeline stage.

Each stage lives in ``urbannav_cli/<stage>/cli.py`` and exposes either ``command`` (a plain
function, registered under the stage name) or ``app`` (a typer group). Stages whose module does
not exist yet are absent from the CLI, never stubbed. Modules are imported lazily, on use.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import sys
from pathlib import Path

import typer
from typer.core import TyperCommand, TyperGroup

from .common.errors import UrbannavError
from .common.runtime import configure_process

# (subcommand name, module). Order = order of data flow; shown in --help in this order.
STAGES = [
    ("simulate", "urbannav_cli.simulate.cli"),
    ("convert", "urbannav_cli.grid.cli"),
    ("decompose", "urbannav_cli.blocks.cli_decompose"),
    ("index", "urbannav_cli.blocks.cli_index"),
    ("env", "urbannav_cli.env.cli"),
    ("train", "urbannav_cli.agents.cli"),
    ("zermelo", "urbannav_cli.zermelo.cli"),
    ("evaluate", "urbannav_cli.evaluate.cli"),
    ("evaluate-airspace", "urbannav_cli.evaluate.cli_airspace"),
    ("influence", "urbannav_cli.evaluate.cli_influence"),
    ("report", "urbannav_cli.report.cli"),
    ("regimes", "urbannav_cli.report.cli_regimes"),
    ("data", "urbannav_cli.data.cli"),
]


_PACKAGE_DIR = Path(__file__).resolve().parent


def _module_file(module_name: str) -> Path:
    """The source file of a stage module, found without importing its package (whose
    ``__init__`` may pull in gymnasium, torch or numba kernels)."""
    return _PACKAGE_DIR.joinpath(*module_name.split(".")[1:]).with_suffix(".py")


def _module_exists(module_name: str) -> bool:
    return _module_file(module_name).is_file()


def _static_help(module_name: str) -> str:
    """A stage's help text read from its source with :mod:`ast` (no import): the docstring of
    ``command`` or the ``help=`` of ``app = typer.Typer(...)`` -- the same text the loaded
    command shows, so the listing has a single source of truth."""
    tree = ast.parse(_module_file(module_name).read_text())
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == "command":
            return ast.get_docstring(node) or ""
        if (isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "app" for t in node.targets)
                and isinstance(node.value, ast.Call)):
            for kw in node.value.keywords:
                if kw.arg == "help" and isinstance(kw.value, ast.Constant):
                    return str(kw.value.value)
    return ""


class LazyStageGroup(TyperGroup):
    """Imports a stage's module only when that stage runs, so ``urbannav --help`` and
    ``urbannav data …`` do not pay for importing torch, pyvista and every numba kernel (several
    seconds per call). The top-level help lists stages from their source text (:func:`_static_help`)."""

    _listing = False

    def list_commands(self, ctx):
        return [name for name, module_name in STAGES if _module_exists(module_name)]

    def format_help(self, ctx, formatter):
        self._listing = True
        try:
            return super().format_help(ctx, formatter)
        finally:
            self._listing = False

    def get_command(self, ctx, name):
        module_name = dict(STAGES).get(name)
        if module_name is None or not _module_exists(module_name):
            return None
        if self._listing:  # help listing only: a stand-in carrying the stage's help text
            return TyperCommand(name, help=_static_help(module_name))
        module = importlib.import_module(module_name)
        if hasattr(module, "app"):
            command = typer.main.get_command(module.app)
        else:
            single = typer.Typer(pretty_exceptions_enable=False)
            single.command(name)(module.command)
            command = typer.main.get_command(single)
        command.name = name
        return command


app = typer.Typer(
    cls=LazyStageGroup,
    help="urbannav: UAV navigation in a 3D turbulent urban flow (simulate → convert → decompose → "
    "index → train / zermelo → evaluate → report).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """urbannav: UAV navigation in a 3D turbulent urban flow."""


def line_buffer_std_streams() -> None:
    """Make stdout and stderr flush at every newline, so a stage's log file (``> log 2>&1`` under
    Snakemake or Slurm) fills while the stage runs instead of when its block buffer fills or the
    process exits. Called by :func:`main` (here, not in ``common/progress.py``, so that
    ``urbannav --help`` does not import rich.progress)."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            reconfigure(line_buffering=True)


def main() -> None:
    """Entry point: run the app; :class:`UrbannavError` becomes ``error: ...`` and exit code 1."""
    # offscreen VTK and numba's workqueue layer (its OpenMP workers spin beside torch's OpenMP runtime
    # and on a loaded 2-core machine: workqueue measured 3-7x faster for training, evaluation, simulate)
    configure_process()
    line_buffer_std_streams()  # a stage's log fills while it runs
    try:
        app()
    except UrbannavError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
