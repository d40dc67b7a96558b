"""``urbannav data``: verify, lineage, status and settle over ``data_manifest/<profile>/``; convert-checkpoint
rewrites checkpoints of the old pickled format (:mod:`.convert`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import typer
from rich.console import Console

from ..common.errors import fail
from ..common.progress import console as diagnostics  # stderr
from . import checks

app = typer.Typer(help="Data versioning: verify hashes, show lineage, find stale stages; convert old checkpoints.",
                  no_args_is_help=True)
results = Console()  # stdout: the per-file and per-stage findings; summaries and errors go to stderr

ManifestOpt = typer.Option(None, "--manifest", help="Manifest root directory (default: $URBANNAV_MANIFEST, "
                                                     "else the nearest data_manifest/ in this or a parent directory).")


def find_manifest(manifest: Path | None) -> Path:
    """``--manifest``, else ``$URBANNAV_MANIFEST``, else the nearest ``data_manifest`` at or above the cwd."""
    if manifest is not None:
        return manifest
    if os.environ.get("URBANNAV_MANIFEST"):
        return Path(os.environ["URBANNAV_MANIFEST"])
    for d in (Path.cwd(), *Path.cwd().parents):
        if (d / "data_manifest").is_dir():
            return d / "data_manifest"
    return Path("data_manifest")


def _profile_dirs(manifest: Path | None, profile: str | None) -> list[Path]:
    manifest = find_manifest(manifest)
    if not manifest.is_dir():
        fail(f"{manifest}: manifest directory not found")
    dirs = [manifest / profile] if profile else sorted(p for p in manifest.iterdir() if p.is_dir())
    for d in dirs:
        if not d.is_dir():
            fail(f"{d}: no records for profile '{d.name}'")
    return dirs


@app.command()
def verify(profile: str = typer.Option(None, help="Profile to check (default: all)."), manifest: Path = ManifestOpt):
    """Re-hash every recorded output and name any file changed or removed after it was written."""
    bad = 0
    for d in _profile_dirs(manifest, profile):
        n, problems = checks.verify(d)
        for p in problems:
            results.print(f"[red]FAIL[/] {d.name}/{p.line()}", soft_wrap=True)
        bad += len(problems)
        diagnostics.print(f"verify {d.name}: {n} files, {len(problems)} problems")
    raise typer.Exit(1 if bad else 0)


@app.command()
def lineage(path: Path, manifest: Path = ManifestOpt, as_json: bool = typer.Option(False, "--json")):
    """Print the chain of stage records behind an output file or directory."""
    chain = checks.lineage(_profile_dirs(manifest, None), path)
    if not chain:
        fail(f"{path}: not an output of any recorded stage")
    if as_json:
        print(json.dumps(chain, indent=2))
        return
    for depth, rec in enumerate(chain):
        if "missing_record" in rec:
            print(f"{'  ' * depth}<- {rec['stage']} (record {rec['missing_record'][:12]} no longer present)")
            continue
        outs = ", ".join(sorted({str(Path(o['path']).parent) for o in rec['outputs']}))[:120]
        print(f"{'  ' * depth}{'<- ' if depth else ''}{rec['stage']} [{rec['profile']}] "
              f"commit {str(rec.get('git_commit'))[:10]}: {len(rec['outputs'])} files in {outs}")


@app.command()
def status(profile: str = typer.Option(None, help="Profile to check (default: all)."), manifest: Path = ManifestOpt):
    """Say which stages are stale (inputs or outputs changed, or upstream re-run)."""
    stale = 0
    for d in _profile_dirs(manifest, profile):
        for stage, state in checks.status(d).items():
            stale += state != "ok"
            results.print(f"{d.name}/{stage}: {'[green]' if state == 'ok' else '[yellow]'}{state}[/]", soft_wrap=True)
    raise typer.Exit(1 if stale else 0)


@app.command()
def settle(profile: str = typer.Option(None, help="Profile to settle (default: all)."), manifest: Path = ManifestOpt,
           dry_run: bool = typer.Option(False, "--dry-run", help="Only say what would be stamped.")):
    """Stamp the outputs of every up-to-date stage (hashes as recorded) newer than their inputs,
    in lineage order, so Snakemake does not rerun them after a fresh clone or a byte-identical rebuild.

    Stale stages are left alone: Snakemake reruns them, and whatever depends on them.
    """
    settled, stale, stamped = checks.settle(_profile_dirs(manifest, profile), apply=not dry_run)
    for key in stale:
        results.print(f"{key}: [yellow]stale, left for Snakemake to rerun[/]", soft_wrap=True)
    verb = "to stamp" if dry_run else "stamped"
    diagnostics.print(f"settle: {len(settled)} up-to-date stages, {stamped} files and folders {verb} in lineage "
                      f"order; {len(stale)} stale left as they are")


@app.command("convert-checkpoint")
def convert_checkpoint(paths: list[Path] = typer.Argument(..., help="checkpoint files (*.pt), or folders to search "
                                                                     "for them (a run directory, results/)"),
                       manifest: Path = ManifestOpt):
    """Rewrite checkpoints written before format_version 2 in the format that loads without running code,
    in place (weights and every value bit for bit the same), and update the manifest records that hash them.

    ONLY FOR FILES YOU TRUST: the old format is a pickle, and converting it runs whatever it holds
    (urbannav evaluate, influence and train --resume refuse such a file unread). A file already in
    format 2 is left as it is; nothing is written unless every file converts.
    """
    from .convert import convert_checkpoints

    converted, current, written = convert_checkpoints(paths, find_manifest(manifest))
    for path, old, new in converted:
        results.print(f"{path}: converted to format 2 (sha256 {old['sha256'][:12]} → {new['sha256'][:12]})",
                      soft_wrap=True)
    for path in current:
        results.print(f"{path}: already in format 2", soft_wrap=True)
    diagnostics.print(f"convert-checkpoint: {len(converted)} converted, {len(current)} already in format 2; "
                      f"{len(written)} manifest records updated")
