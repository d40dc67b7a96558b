"""``urbannav train``: build the env and agent from the config, run the PPO core, log and checkpoint.

Run directory layout (checkpoints in the format of :mod:`.checkpoint`, which loads without running code):
- ``checkpoint.pt``: final policy (variant name, arch, the variant's merged ``agents`` section, model
  config, flow input, obs-normalisation stats, env-config hash);
- ``checkpoints/iter_NNNNNN.pt``: periodic full trainer state (``--resume`` continues from the last);
- ``progress.csv``: one row per iteration (:data:`PROGRESS_COLUMNS`; a shared airspace,
  ``env.airspace.n_uavs`` > 1, adds the ``conflict`` rate after the other rates: :func:`progress_columns`);
- ``episodes.csv``: one row per finished episode (:data:`EPISODE_COLUMNS`, a shared airspace adds the
  ``conflict`` flag: :func:`episode_columns`); a UAV-episode of an airspace is a row like any other;
- ``tb/``: TensorBoard events when tensorboard is importable.

The CLI trains in the hidden sibling ``.<name>.partial`` of ``<out>`` (:func:`staging_dir`) and
renames it to ``<out>`` when the run has finished, so ``<out>`` is a finished run or absent, as every
stage's output is. A run that was killed (a scheduler's time limit, Ctrl-C) leaves the partial run;
the same command run again continues it from its last periodic checkpoint, bit for bit (Snakemake
deletes a failed job's declared output, ``<out>``, but knows nothing of the partial run, so a rerun
job resumes too). Readers that list a train folder skip hidden names.
"""

from __future__ import annotations

import csv
import math
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..common.atomic import atomic_file
from ..common.errors import fail
from ..common.vocabulary import AIRSPACE_OUTCOMES, ENDED_OUTCOMES, RATE_COLUMNS, Arch, Outcome
from .checkpoint import write_checkpoint
from .flow_input import apply_flow_input, env_flow_obs
from .networks import make_agent
from .policy import env_config_hash, model_config, read_checkpoint
from .ppo import PPO, PPOConfig, resolve_device
from .variants import flow_input, variant_config

PROGRESS_COLUMNS = ["iteration", "global_step", "wall_time", "sps", "episodes", "return", "normalized_return",
                    *RATE_COLUMNS, "episode_length", "pg_loss", "v_loss",
                    "entropy", "aux_loss", "approx_kl", "clipfrac", "explained_variance", "learning_rate",
                    "ent_coef", "flow_hit_rate"]
# The terminal outcomes episodes.csv flags, one 0/1 column each (a timeout is a row with none of them).
EPISODE_OUTCOMES = (Outcome.SUCCESS, Outcome.CRASH, Outcome.OUT_OF_BOUNDS)
EPISODE_COLUMNS = ["iteration", "global_step", "return", "length", "outcome", *(o.word for o in EPISODE_OUTCOMES)]


def shared_airspace(cfg: dict) -> bool:
    """Whether ``cfg`` flies several UAVs an airspace (``env.airspace.n_uavs`` > 1)."""
    return int(cfg["env"]["airspace"]["n_uavs"]) > 1


def rate_outcomes(airspace: bool) -> tuple[Outcome, ...]:
    """The outcomes whose rates a run logs: :data:`ENDED_OUTCOMES`, and the conflict in a shared airspace."""
    return ENDED_OUTCOMES + (AIRSPACE_OUTCOMES if airspace else ())


def progress_columns(airspace: bool) -> list[str]:
    """The ``progress.csv`` header: :data:`PROGRESS_COLUMNS`, with ``conflict`` after the rates in a shared airspace."""
    if not airspace:
        return PROGRESS_COLUMNS
    at = PROGRESS_COLUMNS.index(RATE_COLUMNS[-1]) + 1
    return [*PROGRESS_COLUMNS[:at], *(o.word for o in AIRSPACE_OUTCOMES), *PROGRESS_COLUMNS[at:]]


def episode_outcomes(airspace: bool) -> tuple[Outcome, ...]:
    """The outcomes ``episodes.csv`` flags: :data:`EPISODE_OUTCOMES`, and the conflict in a shared airspace."""
    return EPISODE_OUTCOMES + (AIRSPACE_OUTCOMES if airspace else ())


def episode_columns(airspace: bool) -> list[str]:
    """The ``episodes.csv`` header: :data:`EPISODE_COLUMNS`, with the ``conflict`` flag in a shared airspace."""
    return EPISODE_COLUMNS + ([o.word for o in AIRSPACE_OUTCOMES] if airspace else [])


KEEP_CHECKPOINTS = 2
# Keys of the agents section that say how a run executes, not what it computes: a resume may change them.
RESUME_NEUTRAL_AGENT_KEYS = ("seeds", "torch_threads", "device")


def staging_dir(run_dir: str | Path) -> Path:
    """Where the CLI trains the run that ends in ``run_dir``: its hidden sibling ``.<name>.partial``."""
    run_dir = Path(run_dir)
    return run_dir.with_name(f".{run_dir.name}.partial")


def variant_obs_mode(arch: str) -> str:
    """The env observation mode of network family ``arch``: ``dict`` for flow-gtrxl, else ``flat``."""
    return "dict" if arch == Arch.FLOW_GTRXL else "flat"


def make_env(cfg: dict, arch: str, index_dir: Path | None, num_envs: int):
    """The batched training env on the train split (analytic flow when ``index_dir`` is None);
    ``cfg`` is the variant's config, whose ``agents.flow_gtrxl.flow_input`` ``onboard`` makes the
    env build the onboard flow history."""
    from ..env import UrbanFlowNavVec, make_flow

    flow = make_flow(cfg, index_dir=index_dir, split="train")
    return UrbanFlowNavVec(num_envs, cfg=cfg, flow=flow, split="train", obs_mode=variant_obs_mode(arch),
                           autoreset=True, flow_obs=env_flow_obs(flow_input(cfg["agents"])))


def env_snapshot(venv) -> dict:
    """The env's episode state for a checkpoint: its ``get_state()`` (the ``state_dict`` convention:
    plain arrays and RNG states, never the flow). An env without ``get_state``/``set_state`` is refused."""
    if not (callable(getattr(venv, "get_state", None)) and callable(getattr(venv, "set_state", None))):
        fail(f"{type(venv).__name__}: a training env needs get_state() and set_state() for its checkpoints")
    return {"get_state": venv.get_state()}


def restore_env(venv, snapshot: dict, path: Path) -> None:
    """Put the env back into the state :func:`env_snapshot` saved in checkpoint ``path``."""
    if "get_state" not in snapshot:
        fail(f"{path}: its env state predates get_state()/set_state() and cannot be resumed; start a new run")
    venv.set_state(snapshot["get_state"])


class EpisodeStats:
    """Per-iteration episode aggregates; the normalised return uses the run's running min/max return
    (the paper's ``(R - min R_all) / (max R_all - min R_all)``). ``outcomes``: those whose rates are
    reported (:func:`rate_outcomes`)."""

    def __init__(self, outcomes: tuple[Outcome, ...] = ENDED_OUTCOMES):
        self.min_return, self.max_return = math.inf, -math.inf
        self.outcomes = outcomes

    def summarize(self, episodes: list[dict]) -> dict:
        if not episodes:
            keys = ("return", "normalized_return", *(o.word for o in self.outcomes), "episode_length")
            return {k: float("nan") for k in keys} | {"episodes": 0}
        returns = np.array([e["return"] for e in episodes])
        outcome = np.array([e["outcome"] for e in episodes])
        self.min_return = min(self.min_return, float(returns.min()))
        self.max_return = max(self.max_return, float(returns.max()))
        span = self.max_return - self.min_return
        normalized = (returns - self.min_return) / span if span > 0 else np.zeros_like(returns)
        return {"episodes": len(episodes), "return": float(returns.mean()), "normalized_return": float(normalized.mean()),
                **{o.word: float(np.mean(outcome == int(o))) for o in self.outcomes},
                "episode_length": float(np.mean([e["length"] for e in episodes]))}


class CsvLog:
    """Append-only CSV with a header; on resume, rows past the checkpoint's iteration are dropped."""

    def __init__(self, path: Path, columns: list[str], keep_until_iteration: int | None):
        self.path, self.columns = path, columns
        rows = []
        if keep_until_iteration is not None and path.exists():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= keep_until_iteration]
        with atomic_file(path) as tmp:
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, columns)
                writer.writeheader()
                writer.writerows(rows)
        self.file = open(path, "a", newline="")
        self.writer = csv.DictWriter(self.file, columns, extrasaction="ignore")

    def write(self, rows: list[dict]) -> None:
        self.writer.writerows(rows)
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = sorted((run_dir / "checkpoints").glob("iter_*.pt"))
    return found[-1] if found else None


def _tensorboard(run_dir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(run_dir / "tb"))


def train(cfg: dict, variant: str, seed: int, run_dir: str | Path, index_dir: str | Path | None = None,
          resume: bool = False, total_timesteps: int | None = None, env_factory: Callable | None = None,
          on_iteration: Callable[[int, dict], None] | None = None, show_progress: bool = True,
          staging: str | Path | None = None) -> dict:
    """Train ``variant`` (a name of the ``agents.variants`` registry) with ``seed`` into ``run_dir``;
    returns the final summary row. The variant's ``arch`` picks the network, its merged ``agents``
    section (:func:`urbannav_cli.agents.variants.resolve_variant`) is what the PPO core, the network
    and the env read, and what the checkpoints record.

    ``env_factory(cfg, arch, num_envs)`` replaces the real env (tests, benchmarks); ``cfg`` is the
    variant's config. Either env is wrapped for ``flow_input`` zero/shuffle (:mod:`.flow_input`).
    ``on_iteration(iteration, row)`` is called after each logged iteration (tests use it to stop).
    The seed initialises the networks through torch's global RNG inside :func:`torch.random.fork_rng`,
    so the caller's global RNG state is the same after the call; torch's thread count is the
    caller's (the CLI sets ``agents.torch_threads``, :func:`urbannav_cli.common.runtime.set_torch_threads`).

    ``staging`` (the CLI: :func:`staging_dir`): train there and rename it to ``run_dir`` at the end.
    When it holds a periodic checkpoint (a killed run), the run continues from it without
    ``resume``; ``resume`` with nothing staged continues the run in ``run_dir`` in place.
    """
    with torch.random.fork_rng(devices=[]):
        if staging is None:
            return _train(cfg, variant, seed, run_dir, index_dir, resume, total_timesteps, env_factory,
                          on_iteration, show_progress)
        return _train_staged(cfg, variant, seed, Path(run_dir), Path(staging), index_dir, resume, total_timesteps,
                             env_factory, on_iteration, show_progress)


def _train_staged(cfg: dict, variant: str, seed: int, run_dir: Path, staging: Path, index_dir, resume: bool,
                  total_timesteps, env_factory, on_iteration, show_progress) -> dict:
    """:func:`train` with ``staging``: resume or start the run in ``staging``, then rename it to ``run_dir``."""
    from ..common.progress import console

    staged = latest_checkpoint(staging)
    finished = run_dir.exists() and any(run_dir.iterdir())
    if staged is None and resume:  # nothing interrupted: continue the run in run_dir where it is
        return _train(cfg, variant, seed, run_dir, index_dir, True, total_timesteps, env_factory, on_iteration,
                      show_progress)
    if finished:
        fail(f"{run_dir}: already holds a run"
             + (f", and {staging} an interrupted one; remove one of them" if staged is not None else
                "; pass --resume to continue it or choose a new --out"))
    if staged is None and staging.exists():  # killed before its first checkpoint: nothing to resume
        console.print(f"train: {staging} holds no checkpoint to resume from; starting the run over")
        shutil.rmtree(staging)
    if staged is not None:
        console.print(f"train: resuming the interrupted run in {staging} from {staged.name}")
    result = _train(cfg, variant, seed, staging, index_dir, staged is not None, total_timesteps, env_factory,
                    on_iteration, show_progress, final_dir=run_dir)
    if run_dir.exists():
        run_dir.rmdir()  # empty (checked above): a directory Snakemake or the user made for the output
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    staging.rename(run_dir)
    return result


def _train(cfg: dict, variant: str, seed: int, run_dir: str | Path, index_dir: str | Path | None, resume: bool,
           total_timesteps: int | None, env_factory: Callable | None,
           on_iteration: Callable[[int, dict], None] | None, show_progress: bool,
           final_dir: Path | None = None) -> dict:
    """:func:`train`'s body, run inside its forked torch RNG (``final_dir``: where the run will end,
    for the summary line, when ``run_dir`` is its staging directory)."""
    arch, cfg = variant_config(cfg, variant)  # from here on, cfg["agents"] is the variant's section
    feed = flow_input(cfg["agents"])
    run_dir = Path(run_dir)
    index_dir = None if index_dir is None else Path(index_dir)
    ppo_cfg = PPOConfig.from_config(cfg)
    device = resolve_device(cfg["agents"]["device"])  # before anything is built: cuda without a GPU stops here
    num_envs, num_steps = ppo_cfg.num_envs, ppo_cfg.num_steps
    total = int(total_timesteps if total_timesteps is not None else ppo_cfg.total_timesteps)
    if total <= 0:
        fail(f"--total-timesteps: must be positive, got {total}")
    iterations = max(1, total // (num_envs * num_steps))
    env_hash = env_config_hash(cfg, index_dir)  # the flow source too: a policy is tied to the wind it learnt

    checkpoint_path, saved = _resume_checkpoint(run_dir, resume, variant, env_hash, seed, cfg["agents"], total)

    torch.manual_seed(seed)  # network initialisation (the forked global RNG); the PPO core has its own generator
    venv = env_factory(cfg, arch, num_envs) if env_factory else make_env(cfg, arch, index_dir, num_envs)
    venv = apply_flow_input(venv, feed, seed)
    obs_space = venv.single_observation_space
    obs_dim = int((obs_space["main_obs"] if variant_obs_mode(arch) == "dict" else obs_space).shape[0])
    action_dim = int(venv.single_action_space.shape[0])
    action_scale = np.asarray(venv.single_action_space.high, np.float32)
    agent = make_agent(arch, obs_dim, action_dim, cfg)
    ppo = PPO(agent, venv, ppo_cfg, seed, action_scale, iterations, device=device)
    airspace = shared_airspace(cfg)
    stats = EpisodeStats(rate_outcomes(airspace))
    wall_before = 0.0
    if saved is not None:
        ppo.load_state_dict(saved["ppo"])
        restore_env(venv, saved["env"], checkpoint_path)
        stats.min_return, stats.max_return = saved["return_range"]
        wall_before = float(saved["wall_time"])
    elif (run_dir / "checkpoints").exists() and any((run_dir / "checkpoints").iterdir()):
        fail(f"{run_dir}: already holds checkpoints; pass --resume to continue or choose a new --out")

    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "checkpoints").mkdir(exist_ok=True)
    keep = ppo.iteration if saved is not None else None
    progress_log = CsvLog(run_dir / "progress.csv", progress_columns(airspace), keep)
    episode_log = CsvLog(run_dir / "episodes.csv", episode_columns(airspace), keep)
    flagged = episode_outcomes(airspace)
    writer = _tensorboard(run_dir)
    meta = {"variant": variant, "arch": arch, "agents_cfg": cfg["agents"], "flow_input": feed, "seed": seed,
            "total_timesteps": total,
            "env_hash": env_hash, "model_cfg": model_config(cfg), "obs_dim": obs_dim, "action_dim": action_dim,
            "action_scale": action_scale, "obs_mode": variant_obs_mode(arch)}
    checkpoint_every = ppo_cfg.checkpoint_every  # >= 1 (schema)
    start = time.perf_counter()
    row: dict = {}
    recent: list[dict] = []

    from rich.progress import TextColumn

    from ..common.progress import make_progress, summary

    with make_progress(TextColumn("{task.fields[metrics]}")) as bar:
        task = bar.add_task(f"train {variant} s{seed}", total=iterations, completed=ppo.iteration, metrics="",
                            visible=show_progress)
        while ppo.iteration < iterations:
            iter_start = time.perf_counter()
            losses, episodes = ppo.iterate()
            iteration_time = time.perf_counter() - iter_start
            row = {"iteration": ppo.iteration, "global_step": ppo.global_step,
                   "wall_time": wall_before + time.perf_counter() - start,
                   "sps": num_envs * num_steps / iteration_time, **stats.summarize(episodes), **losses,
                   **getattr(venv, "flow_stats", dict)()}  # flow_hit_rate: block pool only (else empty)
            progress_log.write([row])
            episode_log.write([{"iteration": ppo.iteration, **e,
                                **{o.word: int(e["outcome"] == int(o)) for o in flagged}} for e in episodes])
            if writer is not None:
                _log_scalars(writer, row, ppo.global_step, progress_log.columns)
            recent = (recent + episodes)[-200:]
            if ppo.iteration % checkpoint_every == 0 or ppo.iteration == iterations:
                save_checkpoint(run_dir, ppo, venv, stats, meta, wall_before + time.perf_counter() - start)
            window = stats.summarize(recent) if recent else {"success": float("nan"), "return": float("nan")}
            bar.update(task, completed=ppo.iteration,
                       metrics=f"SPS {row['sps']:.0f}  success {window['success']:.2f}  return {window['return']:.1f}")
            if on_iteration is not None:
                on_iteration(ppo.iteration, row)
    progress_log.close()
    episode_log.close()
    if writer is not None:
        writer.close()

    final = {**meta, "agent": agent.state_dict(), "normalizer": ppo.normalizer.state_dict(),
             "iterations": ppo.iteration, "global_step": ppo.global_step}
    write_checkpoint(run_dir / "checkpoint.pt", final)
    window = stats.summarize(recent)
    wall = wall_before + time.perf_counter() - start
    summary("train", f"{variant} seed {seed}: {ppo.global_step} steps in {wall:.1f} s "
            f"({ppo.global_step / max(wall, 1e-9):.0f} SPS overall), success over last {len(recent)} episodes "
            f"{window['success']:.3f}, crash {window['crash']:.3f} → {(final_dir or run_dir) / 'checkpoint.pt'}")
    return {**row, "final_success": window["success"], "final_crash": window["crash"], "wall": wall}


def _resume_checkpoint(run_dir: Path, resume: bool, variant: str, env_hash: str, seed: int, agents: dict,
                       total: int) -> tuple[Path | None, dict | None]:
    """(path, contents) of the checkpoint a ``resume`` continues from ((None, None) without ``resume``).

    Fails when ``resume`` finds no checkpoint, or one of another variant, env, seed or agents settings."""
    checkpoint_path = latest_checkpoint(run_dir) if resume else None
    if resume and checkpoint_path is None:
        fail(f"{run_dir / 'checkpoints'}: --resume given but no checkpoint found")
    saved = read_checkpoint(checkpoint_path) if checkpoint_path else None
    if saved is not None:
        for key, value in (("variant", variant), ("env_hash", env_hash), ("seed", seed)):
            if saved.get(key) != value:
                fail(f"{checkpoint_path}: checkpoint has {key}={saved.get(key)!r}, this run has {value!r}")
        changed = _changed_agent_settings(saved, agents, total)
        if changed:
            fail(f"{checkpoint_path}: checkpoint was trained with other settings ({', '.join(changed)}); "
                 f"restore them, or remove the checkpoints to start over")
    return checkpoint_path, saved


def _log_scalars(writer, row: dict, global_step: int, columns: list[str]) -> None:
    """Write the finite float ``columns`` (the progress header) of a progress ``row`` to TensorBoard as ``train/<column>``."""
    for key in columns[3:]:
        if isinstance(row.get(key), float) and math.isfinite(row[key]):
            writer.add_scalar(f"train/{key}", row[key], global_step)


def schedule_depends_on_budget(ppo: dict) -> bool:
    """Whether an ``agents.ppo`` section's schedules read the budget: a learning rate annealed to 0 at
    ``total_timesteps``, or an entropy coefficient moving from ``ent_coef`` to ``ent_coef_final``.
    Without either, iteration k computes the same update whatever the budget, so a run resumed with a
    larger budget continues bit for bit as a run trained with that budget from the start."""
    return bool(ppo.get("anneal_lr")) or ppo.get("ent_coef") != ppo.get("ent_coef_final")


def _changed_agent_settings(saved: dict, agents: dict, total: int) -> list[str]:
    """The settings a checkpoint was trained with that this run changes: keys of the agents section
    (dotted; :data:`RESUME_NEUTRAL_AGENT_KEYS` aside) and ``total_timesteps`` (checkpoints that
    predate these fields are not compared on them). A larger budget is no change when neither the
    checkpoint's schedules nor this run's depend on it (:func:`schedule_depends_on_budget`): that
    resume extends the run."""
    changed = []
    old = saved.get("agents_cfg")
    old_ppo = old.get("ppo", {}) if isinstance(old, dict) else {}
    extends = ("total_timesteps" in saved and total > int(saved["total_timesteps"]) and isinstance(old, dict)
               and not schedule_depends_on_budget(old_ppo) and not schedule_depends_on_budget(agents["ppo"]))
    if "total_timesteps" in saved and int(saved["total_timesteps"]) != total and not extends:
        why = ("a budget can grow on resume, not shrink" if total < int(saved["total_timesteps"]) else
               "agents.ppo.anneal_lr or ent_coef → ent_coef_final makes the schedule depend on the budget")
        changed.append(f"total timesteps {saved['total_timesteps']} → {total}: {why}")
    if isinstance(old, dict):
        def leaves(tree: dict, prefix: str = "agents") -> dict:
            out = {}
            for key, value in tree.items():
                if prefix == "agents" and key in RESUME_NEUTRAL_AGENT_KEYS:
                    continue
                out.update(leaves(value, f"{prefix}.{key}") if isinstance(value, dict) else {f"{prefix}.{key}": value})
            return out
        before, after = leaves(old), leaves(agents)
        if extends:  # the budget was compared above
            before.pop("agents.ppo.total_timesteps", None)
            after.pop("agents.ppo.total_timesteps", None)
        changed += sorted(key for key in before.keys() | after.keys() if before.get(key) != after.get(key))
    return changed


def save_checkpoint(run_dir: Path, ppo: PPO, venv, stats: EpisodeStats, meta: dict, wall_time: float) -> Path:
    """Write ``checkpoints/iter_NNNNNN.pt`` atomically and prune all but the last few."""
    path = run_dir / "checkpoints" / f"iter_{ppo.iteration:06d}.pt"
    state = {**meta, "ppo": ppo.state_dict(), "env": env_snapshot(venv),
             "return_range": (stats.min_return, stats.max_return), "wall_time": wall_time}
    write_checkpoint(path, state)
    for old in sorted((run_dir / "checkpoints").glob("iter_*.pt"))[:-KEEP_CHECKPOINTS]:
        old.unlink()
    return path
