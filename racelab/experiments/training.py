"""`python -m racelab train` / `evaluate`: the SAC family, TD3, PPO, DQN and Dreamer on a racelab setup, with provenance.

The agents (racelab.agents) know only Gymnasium; this module is where a racelab env, the
shipped demonstrations and an agent meet. A run directory holds:

- ``model.pt``: the final checkpoint (its metadata names the env id and its keyword arguments);
- ``best.pt`` / ``best.json``: the checkpoint at the end of the episode with the fastest training
  lap (paper 000 evaluates each algorithm's best model), when any episode lapped;
- ``log.csv``: one row per episode (env step, return, length, lap completed, lap time, wall time);
- ``losses.csv``: one row per episode with gradient steps, the losses averaged over them;
- ``tensorboard/``: both logs' rows as TensorBoard events (``tensorboard --logdir DIR``; while the
  run trains they are in ``DIR/in_progress/tensorboard/``);
- ``model.json``: the command, seed, steps, wall time, env steps per second, commit, and under
  ``run`` the run's configuration (algorithm, env, track, steps, seed, demonstrations, SACConfig).

Crash safety: a run in progress lives in ``DIR/in_progress/`` (its logs, best model and
``resume.pt``, the resume checkpoint written every ``resume_every`` env steps at an episode's end;
kept out of git). Nothing recorded in ``DIR`` is touched until the run has finished; `commit` then
moves the new files into place, ``model.json`` last. Running again into ``DIR`` continues an
interrupted run of the same configuration (``train --resume DIR`` reads it from ``DIR``), refuses a
run of another configuration unless ``replace``, and leaves no ``best.pt`` of an earlier run.

Checkpoints are data: `evaluate_checkpoint` builds only a registered ``racelab/`` env, from
metadata whose every field is checked first, on a shipped track unless the user names one.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import fields
from pathlib import Path

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)
from racelab.agents import registry
from racelab.atomic import remove_temporaries, run_lock, write_json
from racelab.envs import carracing, generated_tracks
from racelab.envs.env import ARGUMENTS, validate_env_kwargs
from racelab.envs.setups import SETUP_ARGUMENTS, check_setup
from racelab.events import EVENTS_DIR
from racelab.experiments.demos import load_demonstrations
from racelab.experiments.drive import controller_policy, reference_line, summarise
from racelab.experiments.provenance import git_commit, machine, provenance
from racelab.experiments.records import IN_PROGRESS, RUN_FILE, differences, recorded_config
from racelab.paths import DATA_DIR, repo_relative
from racelab.rollout import rollout
from racelab.sim.track import load_track, track_names

DEMO_DIR = DATA_DIR / "demos"
RESUME_FILE = "resume.pt"
# What a finished run moves from in_progress/ into its directory; model.json last, as it marks the run trained.
RUN_FILES = ("log.csv", "losses.csv", "best.pt", "best.json", "model.pt", "model.json")
RESUME_EVERY = 5000  # env steps between resume checkpoints
# The env keyword arguments a checkpoint may record: RaceEnv's (each checked by validate_env_kwargs before
# anything is built), but the render mode, the setups' own (`setups.SETUP_ARGUMENTS`' rules) and F1TenthGenerated-v0's
# track generator's.
ENV_KWARGS = (tuple(name for name in ARGUMENTS if name != "render_mode") + tuple(SETUP_ARGUMENTS)
              + tuple(generated_tracks.ARGUMENTS))
MAX_LINE_POINTS = 100_000
# The ids whose track may be "generated", a new track every episode: the generator's, and CarRacing-v3's own.
NEW_TRACK_IDS = (*generated_tracks.GENERATOR_IDS, carracing.ENV_ID)
RUN_RECORD_BOUNDS = {"steps": 10**9, "seed": 2**32 - 1}  # of a resumed run's record (a seed NumPy takes)


def env_arguments(algorithm: str, track: str, extra: dict | None = None) -> dict:
    """The env's keyword arguments: the track, the user's ``extra`` ones (e.g. chapter 06's lidar
    preprocessing), and for SAC-d (paper 000's dense baseline) the dense reward |v| (1 - beta e_y),
    e_y measured from the racing line."""
    kwargs = {"track": track, **(extra or {})}
    if registry.algorithm(algorithm).dense_reward:
        if track == generated_tracks.GENERATED:
            raise ValueError("sac_d measures its reward from one track's racing line; it cannot train on "
                             f"track={track!r} (a new track every episode)")
        from racelab.sim.vehicle import F1TENTH

        kwargs.update(reward="dense", reference_line=reference_line(load_track(track), F1TENTH, "race").xy.tolist())
    return kwargs


def default_demos(track: str) -> Path:
    if track == generated_tracks.GENERATED:
        raise ValueError(f"track={track!r} (a new track every episode) has no shipped demonstrations; pass --demos FILE")
    return DEMO_DIR / f"{load_track(track).name}_mpc.npz"


# ----------------------------------------------------------------------------------------------
# Run directories
# ----------------------------------------------------------------------------------------------
def run_config(algorithm: str, env_id: str, track: str, steps: int, seed: int, demos=None, env_kwargs=None,
               **config) -> dict:
    """What makes a run this run: two runs with equal configs write the same files (but wall times).
    ``env_kwargs`` (the user's extra env arguments) appear only when given, so runs recorded before
    they existed keep their configuration."""
    extra = {"env_kwargs": dict(env_kwargs)} if env_kwargs else {}
    return json.loads(json.dumps({"algorithm": algorithm, "env_id": env_id, "track": str(track), "steps": steps,
                                  "seed": seed, "demos": None if demos is None else str(demos), **extra,
                                  "config": config}))


def in_progress_config(directory: Path) -> dict | None:
    """The run in progress's record (``in_progress/run.json``), checked as a stranger's file (run
    directories are copied between machines): a racelab env id and algorithm, whole numbers, and
    hyper-parameters within the bounds `train`'s options have. None when there is no run in progress."""
    path = Path(directory) / IN_PROGRESS / RUN_FILE
    if not path.exists():
        return None
    try:
        wanted = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path} is not a run record ({error}): remove {path.parent} to start the run again") from None
    return _checked_run_record(path, wanted)


def _checked_run_record(path: Path, wanted) -> dict:
    from racelab.agents.common import config_from_checkpoint

    if not isinstance(wanted, dict) or not isinstance(wanted.get("config", {}), dict):
        raise ValueError(f"{path} is not a run record: a JSON object with a 'config' object")
    check_ids(path, wanted.get("env_id"), wanted.get("algorithm"))
    for name, high in RUN_RECORD_BOUNDS.items():
        value = wanted.get(name)
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= high:
            raise ValueError(f"{path}: {name} {value!r} is not a whole number in [0, {high:,}]")
    if wanted.get("env_kwargs") is not None and not isinstance(wanted["env_kwargs"], dict):
        raise ValueError(f"{path}: env_kwargs {wanted['env_kwargs']!r} is not an object")
    config_from_checkpoint(path, wanted["config"], registry.algorithm(wanted["algorithm"]).config_class)  # types and bounds, naming the field
    return wanted


def has_progress(directory: Path) -> bool:
    """Whether the run in progress in ``directory`` saved anything worth keeping (a resume checkpoint,
    or its finished model); one stopped before that is simply started again."""
    partial = Path(directory) / IN_PROGRESS
    return (partial / RESUME_FILE).exists() or (partial / "model.json").exists()


def check_run_directory(out: Path, wanted: dict, replace: bool) -> None:
    """Refuse to run into a directory that records, or has in progress, a run of another configuration."""
    in_progress = in_progress_config(out) if has_progress(out) else None
    for kind, recorded in (("recorded", recorded_config(out)), ("in-progress", in_progress)):
        diff = differences(recorded, wanted) if recorded is not None else []
        if diff and not replace:
            raise ValueError(f"{out} holds a {kind} run of another configuration ({', '.join(diff)}); give another "
                             "--out, or pass --replace to replace it (the recorded files stay until the new run ends)")


def commit(out: Path, extra_files: tuple[str, ...] = ()) -> dict:
    """Move a finished run from ``in_progress/`` into ``out``; safe to repeat after a crash part-way.

    The evaluations of the previous run and its model.json go first (they describe other
    checkpoints), then the new files (``extra_files``, e.g. a curriculum's stage checkpoints, with
    them), model.json last; a run that never lapped leaves no best.pt.
    """
    partial = out / IN_PROGRESS
    record = json.loads((partial / "model.json").read_text())
    for name in ("eval.json", "eval_best.json", "model.json"):
        (out / name).unlink(missing_ok=True)
    if record["fastest_training_lap"] is None:
        for name in ("best.pt", "best.json"):
            (out / name).unlink(missing_ok=True)
    if (partial / EVENTS_DIR).exists():  # a folder: os.replace cannot move it onto the previous run's
        shutil.rmtree(out / EVENTS_DIR, ignore_errors=True)
    for name in (*extra_files, EVENTS_DIR, *RUN_FILES):
        if (partial / name).exists():
            os.replace(partial / name, out / name)
    shutil.rmtree(partial)  # what is left: run.json, resume.pt
    return record


def agent_config(algorithm: str, config: dict):
    """The agent's hyper-parameter dataclass (its registry entry's: SACConfig, TD3Config, PPOConfig, DQNConfig
    or DreamerConfig) from ``config``; a field the algorithm's agent does not have (e.g. ``lam`` for td3) is
    an error naming it."""
    entry = registry.algorithm(algorithm)
    cls = entry.config_class
    unknown = sorted(set(config) - {f.name for f in fields(cls)} | ({"variant"} & set(config)))
    if unknown:
        raise ValueError(f"{algorithm} has no option {', '.join('--' + k.replace('_', '-') for k in unknown)} "
                         f"({cls.__name__} fields: {', '.join(f.name for f in fields(cls) if f.name != 'variant')})")
    return entry.make_config(**config)


def follow_the_gap_prefill(env: gym.Env):
    """Dreamer's prefill policy ``(obs, info) -> action``: Follow the Gap (racing_dreamer's) on the
    observation, which must be the lidar alone (no frame stack: the RSSM remembers the past itself)."""
    base = env.unwrapped
    rays = getattr(base, "lidar", None) and len(base.lidar.angles) // base.lidar_pool
    if env.observation_space.shape != (rays,):
        raise ValueError(f"dreamer prefills with Follow the Gap, which needs the observation to be the lidar alone, "
                         f"got {env.observation_space}: give a lidar setup without frame_stack, e.g. --env "
                         "racelab/F1Tenth-v0 --env-kwargs '{\"lidar_pool\": 10, \"lidar_normalize\": true}'")
    return controller_policy("ftg", env)[0]


def prefill_steps(algorithm: str, config: dict) -> int:
    """The env steps a controller drives before the agent does: Dreamer's Follow the Gap prefill (its
    ``learning_starts``). 0 for the other algorithms, whose warm-up is their own (uniform) actions."""
    entry = registry.algorithm(algorithm)
    if not entry.prefill:
        return 0
    return int(config.get("learning_starts", entry.config_class.learning_starts))


def driven_by_agent(row: dict, prefill: int) -> bool:
    """Whether a training episode (a log row: its last env step and its length) began after the prefill."""
    return int(row["env_step"]) - int(row["length"]) >= prefill


def first_lap_step(rows: list[dict], prefill: int = 0) -> int | None:
    """The last env step of the first training episode that lapped and that the agent drove whole."""
    return next((int(r["env_step"]) for r in rows if r["lap_completed"] in (1, "1") and driven_by_agent(r, prefill)),
                None)


def train_agent(algorithm: str, make_env, config, demonstrations=None, **kwargs):
    """The algorithm's training loop (its registry entry's ``train``): on a vector env of ``make_env``
    for an on-policy agent (PPO), else on one ``make_env()``, with the demonstrations for those that
    learn from them and `follow_the_gap_prefill` for those with a prefill (Dreamer)."""
    entry = registry.algorithm(algorithm)
    if entry.demonstrations:
        kwargs["demonstrations"] = demonstrations
    if entry.on_policy:
        return entry.train(make_env, config, **kwargs)
    env = make_env()
    try:
        if entry.prefill:
            kwargs["prefill_policy"] = follow_the_gap_prefill(env)
        return entry.train(env, config, **kwargs)
    finally:
        env.close()


def train_run(algorithm: str, env_id: str, track: str, steps: int, seed: int, out: str | Path,
              demos: str | Path | None = None, progress: bool = True, replace: bool = False,
              resume_every: int = RESUME_EVERY, env_kwargs: dict | None = None, **config) -> dict:
    """Train one run into ``out`` (see the module docstring); returns its model.json record.
    ``env_kwargs``: env arguments beyond the track (validated before anything is written). With
    `generated_tracks.ENV_ID` the track must be "generated" (a new track every episode)."""
    git_commit()  # the code this process runs, before a long run gives anyone time to check out another
    agent_settings = agent_config(algorithm, config)
    if env_id == generated_tracks.ENV_ID and track != generated_tracks.GENERATED:
        raise ValueError(f"{env_id} trains on a new generated track every episode: give --track "
                         f"{generated_tracks.GENERATED} (its default), or --env racelab/F1Tenth-v0 to train on "
                         f"{track!r} alone")
    if env_kwargs:
        if "track" in env_kwargs:
            raise ValueError("--env-kwargs names the track; give it with --track instead")
        check_recorded_env_kwargs("--env-kwargs", {"track": track, **env_kwargs}, "--env-kwargs", env_id)
    out = Path(out)
    with run_lock(out):  # one process at a time writes a run directory
        wanted = run_config(algorithm, env_id, track, steps, seed, demos, env_kwargs, **config)
        check_run_directory(out, wanted, replace)
        partial = out / IN_PROGRESS
        if not replace and recorded_config(out) == wanted and not (partial / "model.json").exists():
            # recorded: this very run; in_progress/ left over only if a commit was cut short after moving model.json
            shutil.rmtree(partial, ignore_errors=True)
            return json.loads((out / "model.json").read_text())
        if in_progress_config(out) not in (None, wanted):  # replaced, or stopped before it saved anything
            shutil.rmtree(partial)
        if (partial / "model.json").exists():  # trained; the commit was cut short
            return commit(out)
    demonstrations = None
    if registry.algorithm(algorithm).demonstrations:
        demonstrations = load_demonstrations(demos or default_demos(track))
    kwargs = env_arguments(algorithm, track, env_kwargs)
    gym.make(env_id, **kwargs).close()  # a bad argument fails here, before the run directory is written
    partial.mkdir(parents=True, exist_ok=True)
    for directory in (out, partial):
        remove_temporaries(directory)
    write_json(partial / RUN_FILE, wanted)
    base = {"algorithm": algorithm, "env_id": env_id, "env_kwargs": kwargs, "seed": seed}
    # The callback's state, saved in and restored from the resume checkpoint with the training state.
    state = {"lap_time_s": math.inf, "env_step": None, "wall_s": 0.0}
    clock = {"start": time.perf_counter(), "last_row": None}
    prefill = prefill_steps(algorithm, config)  # Follow the Gap's laps are not the agent's

    def keep_fastest(agent, row) -> bool:
        state["wall_s"], clock["last_row"] = row["wall_s"], time.perf_counter()
        if (row["lap_completed"] and driven_by_agent(row, prefill) and row["lap_time_s"] is not None
                and row["lap_time_s"] < state["lap_time_s"]):
            state.update(lap_time_s=row["lap_time_s"], env_step=row["env_step"])
            meta = {**base, "training_lap_time_s": row["lap_time_s"], "env_step": row["env_step"]}
            agent.save(partial / "best.pt", metadata=meta, evaluation_only=True)
            write_json(partial / "best.json", meta)
        return False

    agent, history = train_agent(algorithm, lambda: gym.make(env_id, **kwargs), agent_settings, total_steps=steps,
                                 seed=seed, demonstrations=demonstrations, log_csv=partial / "log.csv", progress=progress,
                                 callback=keep_fastest, resume_file=partial / RESUME_FILE, resume_every=resume_every,
                                 resume_extra=state)
    # Training wall time, over every process that worked on the run (the rows' wall_s is cumulative).
    wall = state["wall_s"] + time.perf_counter() - (clock["last_row"] or clock["start"])
    call = (f"racelab.experiments.training.train_run({algorithm!r}, {env_id!r}, {track!r}, steps={steps}, seed={seed}, "
            f"out={str(out)!r}" + (f", demos={str(demos)!r}" if demos else "")
            + (f", env_kwargs={env_kwargs!r}" if env_kwargs else "") + "".join(f", {k}={v!r}" for k, v in config.items()) + ")")
    fastest = {"lap_time_s": state["lap_time_s"], "env_step": state["env_step"]} if state["env_step"] else None
    record = provenance(wall, call=call, **base, steps=steps, fastest_training_lap=fastest,
                        env_steps_per_s=round(steps / wall, 1), episodes=len(history),
                        first_lap_step=first_lap_step(history, prefill),
                        run=wanted)
    agent.save(partial / "model.pt", metadata=record, evaluation_only=True)
    write_json(partial / "model.json", record)
    return commit(out)


# ----------------------------------------------------------------------------------------------
# Checkpoints are data
# ----------------------------------------------------------------------------------------------
def check_recorded_env_kwargs(source, kwargs: dict, field: str = "env_kwargs", env_id: str | None = None) -> None:
    """The env keyword arguments a checkpoint records, within `RaceEnv`'s own bounds
    (`racelab.envs.env.validate_env_kwargs`) and, for the ids of `generated_tracks.GENERATOR_IDS`
    (``env_id``), the track generator's (`generated_tracks.validate_generator_kwargs`); a reference line of at
    most `MAX_LINE_POINTS` points, before it is turned into an array (a stranger's file could
    hold millions)."""
    line = kwargs.get("reference_line")
    if line is not None and not (isinstance(line, list) and len(line) <= MAX_LINE_POINTS):
        raise ValueError(f"{source}: {field}.reference_line must be a list of at most {MAX_LINE_POINTS} [x, y] "
                         "points")
    generator = sorted(set(kwargs) & set(generated_tracks.ARGUMENTS))
    if generator and env_id not in generated_tracks.GENERATOR_IDS:
        raise ValueError(f"{source}: {field} {', '.join(generator)} are arguments of "
                         f"{', '.join(generated_tracks.GENERATOR_IDS[:-1])} and {generated_tracks.GENERATOR_IDS[-1]} only"
                         + (f", not of {env_id}" if env_id else ""))
    try:
        check_setup("setup", **{name: kwargs[name] for name in SETUP_ARGUMENTS if name in kwargs})
        generated_tracks.validate_generator_kwargs({k: kwargs[k] for k in generator})
        validate_env_kwargs({k: v for k, v in kwargs.items() if k not in generator and k not in SETUP_ARGUMENTS})
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def check_ids(source, env_id, algorithm) -> None:
    """A recorded env id must be a registered racelab id (``gym.make("module:Env-v0")`` would import
    ``module``) and the algorithm one of `registry.ALGORITHMS`; ValueError naming ``source`` otherwise."""
    known = {**racelab.ENV_IDS, **racelab.EXTERNAL_IDS}
    if not isinstance(env_id, str) or env_id not in known:
        raise ValueError(f"{source}: env_id {env_id!r} is not a racelab env id (known: {', '.join(known)})")
    if algorithm not in registry.ALGORITHMS:
        raise ValueError(f"{source}: algorithm {algorithm!r} is not one of {', '.join(registry.ALGORITHMS)}")


def env_from_metadata(source, meta: dict, track: str | None = None) -> tuple[str, dict]:
    """The (env id, keyword arguments) a checkpoint's metadata (or a run's model.json) names, every
    field checked before anything is built; ``source`` names the file in errors.

    The id must be a registered ``racelab/`` id (``gym.make("module:Env-v0")`` would import
    ``module``); the keyword arguments only `ENV_KWARGS`, within the env's bounds; the
    track a shipped name (or, for `NEW_TRACK_IDS`, "generated"), unless the user
    passes ``track`` (a name or a path they trust)."""
    if not isinstance(meta, dict):
        raise ValueError(f"{source}: its metadata is not a dict")
    env_id, kwargs = meta.get("env_id"), meta.get("env_kwargs")
    check_ids(source, env_id, meta.get("algorithm"))
    if not isinstance(kwargs, dict) or not set(kwargs) <= set(ENV_KWARGS):
        raise ValueError(f"{source}: env_kwargs must be a dict with keys among {ENV_KWARGS} (what racelab train "
                         f"records), got {sorted(kwargs) if isinstance(kwargs, dict) else kwargs!r}")
    shipped = track_names() + ([generated_tracks.GENERATED] if env_id in NEW_TRACK_IDS else [])
    if track is not None:
        kwargs = {**kwargs, "track": str(track)}
    elif kwargs.get("track") not in shipped:
        raise ValueError(f"{source}: its track {kwargs.get('track')!r} is not a shipped track ({', '.join(shipped)}); "
                         "a checkpoint never chooses a file to read: to evaluate on a track file, pass --track PATH")
    check_recorded_env_kwargs(source, kwargs, env_id=env_id)
    return env_id, kwargs


def check_spaces_fit(checkpoint, agent, env: gym.Env, env_id: str) -> None:
    """Refuse a checkpoint whose observation or action space is not the env's."""
    for name, ours, theirs in (("observation", agent.observation_space, env.observation_space),
                               ("action", agent.action_space, env.action_space)):
        if type(theirs) is not type(ours) or ours != theirs:
            detail = (f"shape {ours.shape} against the env's {getattr(theirs, 'shape', theirs)}"
                      if getattr(theirs, "shape", None) != ours.shape else "same shape, other bounds or dtype")
            raise ValueError(f"checkpoint {checkpoint} does not fit {env_id}: its {name} space differs ({detail})")


def load_agent(checkpoint):
    """The agent (SAC, TD3, PPO, DQN or Dreamer: `registry.agent_classes`) a checkpoint holds, by its kind."""
    from racelab.agents.common import load_checkpoint

    agents = registry.agent_classes()
    data = load_checkpoint(checkpoint, kind=None)
    if data.get("kind") not in agents:
        raise ValueError(f"{checkpoint} holds a {data.get('kind')!r} checkpoint; racelab evaluate knows "
                         f"{', '.join(agents)}")
    return agents[data["kind"]].load(checkpoint, data)


def slim_checkpoint(src, dst, half: bool = False) -> Path:
    """Write ``src``'s agent to ``dst`` as an evaluation-only checkpoint (no optimisers, no target networks;
    ``half``: float16 weights), the file to ship for evaluation. Its metadata gains ``slimmed_from`` (the
    source's name) and ``half``."""
    agent = load_agent(src)
    metadata = {**agent.metadata, "slimmed_from": Path(src).name, "half": half or bool(agent.metadata.get("half"))}
    return agent.save(dst, metadata=metadata, evaluation_only=True, half=metadata["half"])


def evaluate_checkpoint(checkpoint: str | Path, episodes: int = 20, seed: int = 10_000,
                        track: str | None = None, env_kwargs: dict | None = None, sampled: bool = False,
                        distinct_tracks: bool = False, only_first: int | None = None) -> dict:
    """Deterministic-policy episodes from the checkpoint's own env (on ``track`` when given, with the
    user's ``env_kwargs`` over the recorded ones); the same JSON shape as `drive`. On generated tracks
    (``track="generated"``) the result also lists each episode's ``track_seeds``. ``sampled``: the
    actions are drawn from the policy's distribution instead (the policy PPO and SAC train; DQN and
    TD3 act the same either way), torch's generator seeded with each episode's reset seed so that an
    evaluation replays. ``distinct_tracks`` (generated tracks only): the episodes' track seeds are
    drawn without replacement from the env's ``track_seeds`` (`distinct_track_seeds`), each pinned
    with ``reset(options={"track_seed": k})``, instead of each reset drawing its own. ``only_first``: play
    only the first n of the ``episodes`` (a replay of part of an evaluation, whose distinct tracks are
    drawn for its whole count)."""
    import torch

    agent = load_agent(checkpoint)
    meta = agent.metadata
    env_id, kwargs = env_from_metadata(f"checkpoint {checkpoint}", meta, track)
    if env_kwargs:
        kwargs = {**kwargs, **env_kwargs}
        check_recorded_env_kwargs("--env-kwargs", kwargs, "--env-kwargs", env_id)
    env = gym.make(env_id, **kwargs)
    check_spaces_fit(checkpoint, agent, env, env_id)
    actions = []

    def policy(obs, info):
        actions.append(agent.act(obs, deterministic=not sampled))
        return actions[-1]
    generated = kwargs["track"] == generated_tracks.GENERATED
    pinned = [None] * episodes
    if distinct_tracks:
        if not (generated and hasattr(env.unwrapped, "generator")):
            raise ValueError(f"--distinct-tracks draws racelab's generated tracks; {env_id} on track "
                             f"{kwargs['track']!r} has none to draw")
        pinned = [{"track_seed": k} for k in distinct_track_seeds(env.unwrapped.generator["track_seeds"], episodes,
                                                                   seed)]
    runs = []
    for k in range(episodes if only_first is None else min(only_first, episodes)):
        if hasattr(agent, "reset"):  # an agent with a memory (Dreamer's latent state) starts each episode afresh
            agent.reset()
        if sampled:
            torch.manual_seed(seed + k)
        runs.append(rollout(env, policy, seed=seed + k, options=pinned[k]))
    env.close()
    result = summarise(kwargs["track"] if generated else load_track(kwargs["track"]).name, meta["algorithm"], None, runs)
    if generated:  # each episode's own track
        result["track_seeds"] = [r.info.get("track_seed") for r in runs]  # None: CarRacing's own tracks
    result["checkpoint"] = repo_relative(checkpoint)
    result["seed"] = seed  # episode k is reset with seed + k
    result["machine"] = machine()  # a continuous policy's episodes replay on this kind of CPU (`replay`)
    if env_kwargs:
        result["env_kwargs"] = dict(env_kwargs)
    if sampled:
        result["sampled"] = True
    if distinct_tracks:
        result["distinct_tracks"] = True
    result["returns"] = [float(np.round(r.total_reward, 3)) for r in runs]
    result["action_saturation"] = action_saturation(agent, np.array(actions))
    return result


def distinct_track_seeds(track_seeds, episodes: int, seed: int) -> list[int]:
    """`episodes` track seeds from the half-open range `track_seeds`, drawn without replacement by
    ``np.random.default_rng(seed)``: as many distinct tracks as episodes."""
    low, high = track_seeds
    if episodes > high - low:
        raise ValueError(f"--distinct-tracks needs at least {episodes} track seeds, one per episode; track_seeds "
                         f"{list(track_seeds)} holds {high - low}")
    return [int(k) for k in low + np.random.default_rng(seed).choice(high - low, size=episodes, replace=False)]


SATURATED = 0.99  # an action component this close to a bound of the box counts as saturated


def action_saturation(agent, actions: np.ndarray) -> float | None:
    """Share of the steps whose every action component sat at a bound of the box (|a| >= 0.99 in
    [-1, 1] units): paper 001's collapsed TD3 output [1, 1] at every step (Sec. 8.2). None for
    discrete actions."""
    space = agent.action_space
    if not isinstance(space, gym.spaces.Box):
        return None
    if not len(actions):
        return 0.0
    low, high = space.low.ravel(), space.high.ravel()
    normalized = np.array([np.clip(2 * (a.ravel() - low) / (high - low) - 1, -1, 1) for a in actions])
    return float(np.mean(np.all(np.abs(normalized) >= SATURATED, axis=1)))
