"""Evaluate a checkpoint's policy over its task's variants: success rates with intervals.

:func:`evaluate` scores exactly the weights it is given: a run directory's exported
``policy.pt`` (or its checkpoint of ``step``, or the newest checkpoint of a run still training;
:func:`mmil.config.layout.weights_to_score`), a checkpoint or policy file, or a policy already in memory
(a :class:`~mmil.evaluation.loading.LoadedCheckpoint`, as the trainer's periodic evaluation passes
its EMA policy). It writes ``results.json`` (one record per variant, with per-episode records and
the weights file and step), ``results.md``, ``results.png`` and ``videos/*.mp4`` into
``RUN_DIR/eval/`` (or ``out``). Trial i of a variant starts from the same state for every
checkpoint under the same ``seed``, so two checkpoints' results are paired.

The command line is ``python -m mmil.eval`` (:mod:`mmil.eval`); the trainer calls
:func:`evaluate` at the end of a run (:mod:`mmil.trainers.evaluation`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torchrl.envs import EnvBase
from tqdm import tqdm

from mmil.config import layout
from mmil.core.atomic import ensure_writable_dir
from mmil.core.devices import resolve_device
from mmil.core.locks import DirectoryLock
from mmil.errors import ConfigError, UnknownTaskError, UnknownVariantError, check_choice
from mmil.evaluation.config import EvalConfig, occluded_cameras
from mmil.evaluation.episodes import EpisodeTrace
from mmil.evaluation.external import ExternalEnv, check_external_env
from mmil.evaluation.input_masks import recorded_tracker, run_masking
from mmil.evaluation.loading import LoadedCheckpoint, load_for_evaluation
from mmil.evaluation.report import write_report
from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
from mmil.evaluation.rollout import RolloutConfig, run_variant, time_limit
from mmil.evaluation.video import write_episode_video
from mmil.keys import ACTION_DIM, CAMERAS

if TYPE_CHECKING:
    from mmil.policies import ChunkedActor

log = logging.getLogger(__name__)


def inference_overrides(config: EvalConfig, actor: ChunkedActor) -> dict[str, Any]:
    """The actor's effective inference settings when ``config`` overrode any of the policy's,
    else {} (what :attr:`EvalResult.inference` records)."""
    asked = (config.sampler, config.num_inference_steps, config.n_action_steps)
    if all(value is None for value in asked):
        return {}
    return {
        "sampler": actor.sampler,
        "num_inference_steps": actor.num_inference_steps,
        "n_action_steps": actor.n_action_steps,
    }


def resolve_variants(task: str, variants: Sequence[str] | None, env: str = "") -> list[str]:
    """The requested variants of ``task`` (all of them when ``None`` or empty), validated; of the
    env factory ``env`` when given (``TrainConfig.env``): the requested names, else its one
    default (:meth:`~mmil.evaluation.external.ExternalEnv.variant_names`; the env checks the
    names when it builds them).

    Raises:
        UnknownTaskError: ``task`` is not in ``mmil.envs.TASKS`` (and no ``env`` is given).
        UnknownVariantError: a variant is not one of the task's (the message lists them).
    """
    from mmil.envs import TASKS

    if env:
        return ExternalEnv(env, task=task).variant_names(variants)

    check_choice("task", task, TASKS, UnknownTaskError)
    if not variants:
        return list(TASKS[task])
    for v in variants:
        check_choice(f"variant of {task}", v, TASKS[task], UnknownVariantError)
    return list(dict.fromkeys(variants))


def _variant_args(
    loaded: LoadedCheckpoint,
    variants: Sequence[Any] | None,
    env_fn: Callable[..., EnvBase] | None,
) -> list[tuple[str, Any]]:
    """``(name, what env_fn gets as variant)`` of every variant to score: names of the task's
    variants, :class:`~mmil.envs.variants.Variant` objects (their task must be the checkpoint's),
    or, for an :class:`ExternalEnv`, the env's own variant names."""
    from mmil.envs.variants import Variant

    if isinstance(env_fn, ExternalEnv):
        if any(isinstance(v, Variant) for v in variants or ()):
            raise ConfigError(
                f"--variants-from names variants of the built-in simulator; this policy is "
                f"scored in env {env_fn.factory!r}: name its variants with --variants"
            )
        return [(name, name) for name in env_fn.variant_names(variants)]
    if not any(isinstance(v, Variant) for v in variants or ()):
        return [(name, name) for name in resolve_variants(loaded.task, variants)]
    out: dict[str, Any] = {}
    for v in variants:
        if not isinstance(v, Variant):
            out[resolve_variants(loaded.task, [v])[0]] = v
        elif v.task != loaded.task:
            raise ConfigError(
                f"variant {v.name!r} is of task {v.task!r}, the checkpoint's task is "
                f"{loaded.task!r}"
            )
        else:
            out[v.name] = v
    return list(out.items())


def simulator_mismatch(task: str, views: Sequence[str], action_dim: int) -> str | None:
    """Why the simulator cannot score a policy of ``task`` over ``views`` with actions of size
    ``action_dim`` (a dataset of another robot), or None when it can.

    Examples:
        >>> simulator_mismatch("pick_bottle_from_shelf", ("head", "in_hand"), 7) is None
        True
        >>> simulator_mismatch("stack_cups", ("wrist",), 5)
        "task 'stack_cups' is not a built-in task (built-in: pick_bottle_from_shelf, place_banana_on_plate)"
    """
    from mmil.envs import TASKS

    if task not in TASKS:
        return f"task {task!r} is not a built-in task (built-in: {', '.join(TASKS)})"
    foreign = [cam for cam in views if cam not in CAMERAS]
    if foreign:
        return f"cameras {', '.join(foreign)} are not the simulated robot's ({', '.join(CAMERAS)})"
    if action_dim != ACTION_DIM:
        return f"actions of size {action_dim} are not the simulated robot's ({ACTION_DIM})"
    return None


def _default_env_fn() -> Callable[..., EnvBase]:
    from mmil.envs import make_env

    return make_env


def _probe(
    env_fn: ExternalEnv, loaded: LoadedCheckpoint, variant: Any, seed: int, timeout_s: float
) -> None:
    """Build the outside env once and check it fits the policy before any rollout; the check
    resets and steps it in this process, so under the worker timeout (a blocking env is a clear
    error, not a hang)."""
    config = loaded.policy.config
    try:
        with time_limit(timeout_s, f"env {env_fn.factory!r}'s first reset and step"):
            probe = env_fn(variant=variant, image_size=loaded.image_size, seed=seed)
            try:
                check_external_env(
                    probe, env_fn.factory, loaded.views, config.proprio_dim, config.action_dim
                )
            finally:
                probe.close()
    except TimeoutError as exc:
        raise ConfigError(f"{exc} (--worker-timeout): does its reset or step block?") from None


def evaluate(
    checkpoint: str | Path | LoadedCheckpoint,
    variants: Sequence[Any] | None = None,
    config: EvalConfig | None = None,
    *,
    out: str | Path | None = None,
    env_fn: Callable[..., EnvBase] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    **fields: Any,
) -> EvalResult:
    """Roll a checkpoint's policy out over variants and write the report.

    Args:
        checkpoint: a run directory, a checkpoint/policy file, or an already loaded checkpoint.
        variants: variant names of the checkpoint's task or :class:`~mmil.envs.variants.Variant`
            objects of it (:func:`~mmil.evaluation.external.variants_from`); ``None``: all of the
            task's. With an :class:`~mmil.evaluation.external.ExternalEnv`: that env's variant
            names (``None``: its one ``"default"``).
        config: how to score it (:class:`~mmil.evaluation.config.EvalConfig`: trials, seed,
            envs, backend, videos, device, precision, the policy's rollout settings, noise,
            test-time masks, the step limit, the checkpoint step); default ``EvalConfig()``.
        out: output folder (default ``<run dir>/eval``).
        env_fn: factory of the batch-less env, called as ``env_fn(task=, variant=, image_size=,
            seed=, **env_kwargs)`` (default ``mmil.envs.make_env``); must be picklable for the
            parallel backend. An :class:`~mmil.evaluation.external.ExternalEnv` evaluates on your
            own env (checked against the policy's cameras, proprio and action first); a run
            trained with ``TrainConfig.env`` defaults to that env, with its task.
        env_kwargs: extra keyword arguments of ``env_fn``.
        fields: :class:`~mmil.evaluation.config.EvalConfig` fields over ``config``'s
            (``episodes=30, seed=1000``); an unknown name raises ConfigError listing them.

    Returns:
        The :class:`EvalResult` (also written to ``out/results.json``).

    Raises:
        CheckpointError: the checkpoint cannot be loaded.
        UnknownVariantError: a variant is not one of the task's.
        ConfigError: an unavailable device, a ``max_steps`` below 1, a variant of another task,
            or an external env that does not fit the policy.
        OutputPathError: ``out`` cannot be written (checked before any rollout).
    """
    from mmil.policies import ChunkedActor

    config = (config or EvalConfig()).replace(**fields)
    env_kwargs = dict(env_kwargs or {})
    if config.max_steps is not None:
        env_kwargs["max_steps"] = config.max_steps
    max_steps = env_kwargs.get("max_steps")
    if max_steps is not None and (type(max_steps) is not int or max_steps < 1):
        raise ConfigError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    device = str(resolve_device(config.device))
    seed, videos = config.seed, config.videos
    cfg = RolloutConfig(
        episodes=config.episodes,
        num_envs=config.num_envs,
        backend=config.backend,
        seed=seed,
        videos=videos,
        worker_timeout_s=config.worker_timeout_s,
        device=device,
    )
    loaded = (
        checkpoint
        if isinstance(checkpoint, LoadedCheckpoint)
        else load_for_evaluation(checkpoint, device, step=config.step)
    )
    masking = run_masking(config.input_masks, loaded, config.input_tracker)
    occluded = occluded_cameras(config.occlude)
    unknown = [cam for cam in occluded if cam not in loaded.views]
    if unknown:
        raise ConfigError(
            f"camera {unknown[0]!r} to occlude is not one the policy reads. Valid choices: "
            f"{', '.join(loaded.views)}"
        )
    if env_fn is None and loaded.env:
        # A run trained in another simulator is scored there, on its own task.
        env_fn = ExternalEnv(loaded.env, task=loaded.task)
    chosen = _variant_args(loaded, variants, env_fn)
    out_dir = ensure_writable_dir(
        Path(out) if out is not None else layout.eval_dir(loaded.run_dir), "evaluation output --out"
    )
    # One evaluation per output folder: a second one writing the same report would replace it.
    with DirectoryLock(
        out_dir,
        "evaluation output folder",
        advice="wait for that evaluation to finish or choose another --out",
    ):
        builtin = env_fn is None
        if builtin:
            env_fn = _default_env_fn()
        elif isinstance(env_fn, ExternalEnv):
            _probe(env_fn, loaded, chosen[0][1], seed, config.worker_timeout_s)
        # Rendering hints for the simulator, or for a factory that names them (Meta-World's):
        # unmasked rollouts never read the masks, so RGB only halves the render time.
        hinted = builtin or isinstance(env_fn, ExternalEnv)
        if hinted:
            env_kwargs = {"masks": masking is not None, **env_kwargs}
        attention = videos > 0 and bool(loaded.policy.config.attention_views)
        actor = ChunkedActor(
            loaded.policy,
            seed=seed,
            n_action_steps=config.n_action_steps,
            write_attention=attention,
            num_inference_steps=config.num_inference_steps,
            precision=config.precision,
            sampler=config.sampler,
            noise=config.noise,
        )
        if hinted and masking is None and not videos:
            # Render only the frames the actor reads (its To frames before each replanning,
            # every Ta steps): the same rollouts (tests/test_eval_rollout.py), a quarter of the
            # renders at Ta = 8, To = 2 (benchmarks/eval.py).
            env_kwargs.setdefault(
                "render_every", (actor.n_action_steps, loaded.policy.config.n_obs_steps)
            )
        result = EvalResult(
            loaded.task,
            loaded.method,
            checkpoint=str(getattr(checkpoint, "run_dir", checkpoint)),
            seed=seed,
            weights=str(loaded.weights.resolve()) if loaded.weights is not None else "",
            step=loaded.step if loaded.step >= 0 else None,
            noise=config.noise,
            input_masks="none" if masking is None else masking.mode,
            input_tracker=recorded_tracker(masking, loaded.tracker),
            occluded=list(occluded),
            inference=inference_overrides(config, actor),
        )
        # The simulator renders both of its cameras (videos show both); your env, the policy's views.
        cameras = tuple(loaded.views) if isinstance(env_fn, ExternalEnv) else CAMERAS
        bar = tqdm(
            total=config.episodes * len(chosen), desc="eval", unit="ep", disable=not config.progress
        )
        try:
            for name, variant in chosen:
                actor.reset()
                wins = [0, 0]

                def on_record(
                    record: EpisodeRecord, _trace: EpisodeTrace | None, name=name, wins=wins
                ) -> None:
                    wins[0] += record.success
                    wins[1] += 1
                    bar.set_postfix_str(f"{name} {wins[0]}/{wins[1]}")
                    bar.update()

                kwargs = {
                    "task": loaded.task,
                    "variant": variant,
                    "image_size": loaded.image_size,
                    "seed": seed,
                    **env_kwargs,
                }
                records, traces = run_variant(
                    name,
                    env_fn,
                    kwargs,
                    actor,
                    cfg,
                    crop=loaded.crop,
                    cameras=cameras,
                    on_record=on_record,
                    masking=masking,
                    occluded=occluded,
                )
                result.variants.append(VariantResult(name, records))
                for trial, trace in sorted(traces.items()):
                    tag = "success" if trace.record.success else "failure"
                    write_episode_video(
                        trace,
                        out_dir / "videos" / f"{name}_trial{trial:02d}_{tag}.mp4",
                        loaded.views,
                        title=name,
                    )
        finally:
            bar.close()
        write_report(result, out_dir)
        return result
