"""``urbannav regimes``: the regime map across regime profiles (:mod:`urbannav_cli.report.regimes`)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import List, Optional

import typer

from ..common.atomic import atomic_dir
from ..common.errors import fail
from ..common.progress import summary
from .regimes import readme_parts, update_readme, write_regime_map


def command(
    profiles: List[Path] = typer.Argument(..., help="Regime profile YAMLs (config/regimes/*.yaml), in column order."),
    out: Path = typer.Option(Path("results/regimes"), "--out", help="Directory for regime_map.png, regimes.md, "
                                                                     "regimes.json."),
    readme: Optional[Path] = typer.Option(None, "--readme", help="Also rewrite the regime table between the "
                                                                 "<!-- regimes:begin/end --> markers of this file."),
) -> None:
    """Write OUT/regime_map.png, regimes.md and regimes.json: success against V_max/U∞ for every method
    of every regime profile, the key verdicts per regime and the zero-shot transfer, from committed results."""
    tic = time.perf_counter()
    for p in profiles:
        if not p.is_file():
            fail(f"{p}: no such profile file")
    if readme is not None:
        readme_parts(readme)  # refused before anything is written
    out.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out / ".regimes-staging") as tmp:  # every file or none
        regimes = write_regime_map(profiles, tmp)
        names = sorted(p.name for p in tmp.iterdir())
        for name in names:
            shutil.move(str(tmp / name), str(out / name))
    shutil.rmtree(out / ".regimes-staging", ignore_errors=True)
    if readme is not None:
        update_readme(readme, regimes)
    summary("regimes", f"{len(regimes)} regimes, {len(names)} files, {time.perf_counter() - tic:.1f} s → {out}")
