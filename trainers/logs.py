"""Scalar loggers (TorchRL's) and the loss-curve PNG of a run directory.

``csv`` (always, no dependency) writes ``RUN_DIR/logs/scalars/<name>.csv`` rows of
``step,value``; ``--logger tensorboard|wandb|mlflow`` adds that tracker beside it, through
TorchRL's loggers (:func:`make_logger`; each needs its package, ``pip install mmil[<name>]``).

Exactly one row per logged step: the trainer flushes the logger to disk before each checkpoint
(:func:`flush_logger`) and a resumed run first drops the CSV rows after its checkpoint's step
(:func:`truncate_logs`), which the redone steps log again. TensorBoard event files are not
rewritten; TensorBoard shows the later of two events of one step.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger

from mmil.config.layout import LOG_DIR, LOSS_PLOT
from mmil.config.sections import LOGGERS
from mmil.core.atomic import atomic_write, atomic_write_text
from mmil.errors import ConfigError, check_choice


def make_logger(
    kind: str, run_dir: Path, group: str = "", config: dict[str, Any] | None = None
) -> Logger:
    """A TorchRL logger for ``RUN_DIR``: the CSV log always (the loss plot, the resume's
    truncation and the experiment records read it), plus ``kind``'s tracker when it is not csv.

    - ``tensorboard``: event files under ``RUN_DIR/logs`` (the ``tensorboard`` package);
    - ``wandb``: a W&B run named after the run directory in project ``mmil``, in group
      ``group``, with the config; its files under ``RUN_DIR/logs``; ``WANDB_MODE=offline`` keeps
      it on this machine (``wandb sync`` later);
    - ``mlflow``: an MLflow run in experiment ``group`` (else the run's name) at
      ``MLFLOW_TRACKING_URI``, by default the SQLite store ``mlflow.db`` beside the run
      directory (``mlflow ui --backend-store-uri sqlite:///runs/mlflow.db`` shows it).

    ``config`` (the run's resolved config, flat) is logged as its hyperparameters.

    Examples:
        >>> logger = make_logger("csv", Path("/tmp/mmil-doctest-run"))
        >>> logger.log_scalar("loss", 0.5, step=1)
    """
    check_choice("logger", kind, LOGGERS)
    csv = CSVLogger(exp_name=LOG_DIR, log_dir=str(run_dir))
    if kind == "csv":
        tracker = None
    else:
        _needs(kind)
        name = Path(run_dir).name or "run"
        if kind == "tensorboard":
            tracker = TensorboardLogger(exp_name=LOG_DIR, log_dir=str(run_dir))
        elif kind == "wandb":
            from torchrl.record.loggers.wandb import WandbLogger

            save = Path(run_dir) / LOG_DIR
            save.mkdir(parents=True, exist_ok=True)
            tracker = WandbLogger(
                exp_name=name,
                save_dir=str(save),
                project="mmil",
                group=group or None,
                log_env_packages=False,
                offline=os.environ.get("WANDB_MODE") == "offline",
            )
        else:
            from torchrl.record.loggers.mlflow import MLFlowLogger

            # MLflow 3 refuses new file stores: the default is a SQLite store beside the runs.
            default = f"sqlite:///{Path(run_dir).resolve().parent / 'mlflow.db'}"
            uri = os.environ.get("MLFLOW_TRACKING_URI") or default
            tracker = MLFlowLogger(exp_name=group or name, tracking_uri=uri)
            import mlflow

            # MLFlowLogger starts its run without a name: name it after the run directory.
            mlflow.set_tags({"mlflow.runName": name, "mmil.run_dir": str(run_dir)})
    logger = csv if tracker is None else FanOutLogger([csv, tracker])
    if config and tracker is not None:
        tracker.log_hparams(dict(config))
    return logger


#: The package each tracking logger needs, and its extra.
_TRACKER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def _needs(kind: str) -> None:
    package = _TRACKER_PACKAGES[kind]
    if importlib.util.find_spec(package) is None:
        raise ConfigError(
            f"logger {kind!r} needs the {package} package, which is not installed. Install it "
            f"(pip install 'mmil[{kind}]') or use --logger csv. Valid choices: {', '.join(LOGGERS)}"
        )


class FanOutLogger(Logger):
    """Every call to several TorchRL loggers at once (the CSV log beside a tracker).

    Written here because TorchRL's loggers each write to one backend and it has no composite.

    Examples:
        >>> logger = FanOutLogger([CSVLogger("a", "/tmp/mmil-doctest-fan"), CSVLogger("b", "/tmp/mmil-doctest-fan")])
        >>> logger.log_scalar("loss", 1.0, step=1)
    """

    def __init__(self, loggers: list[Logger]) -> None:
        self.loggers = list(loggers)
        super().__init__(exp_name=loggers[0].exp_name, log_dir=str(loggers[0].log_dir))

    def _create_experiment(self) -> None:
        return None

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        for logger in self.loggers:
            logger.log_scalar(name, value, step=step)

    def log_video(self, name: str, video: Any, step: int | None = None, **kwargs: Any) -> None:
        for logger in self.loggers:
            logger.log_video(name, video, step=step, **kwargs)

    def log_hparams(self, cfg: Any) -> None:
        for logger in self.loggers:
            logger.log_hparams(cfg)

    def log_histogram(self, name: str, data: Any, **kwargs: Any) -> None:
        for logger in self.loggers:
            logger.log_histogram(name, data, **kwargs)

    def __repr__(self) -> str:
        return f"FanOutLogger({', '.join(type(x).__name__ for x in self.loggers)})"


def flush_logger(logger: Logger | None) -> None:
    """Put every row logged so far on disk (fsync), e.g. before a checkpoint is written."""
    if isinstance(logger, FanOutLogger):
        for each in logger.loggers:
            flush_logger(each)
    elif isinstance(logger, CSVLogger):
        # CSVExperiment keeps one open file per scalar in ``files``.
        for handle in getattr(logger.experiment, "files", {}).values():
            if not handle.closed:
                handle.flush()
                os.fsync(handle.fileno())
    elif isinstance(logger, TensorboardLogger):
        logger.experiment.flush()


def truncate_logs(run_dir: Path, step: int) -> list[Path]:
    """Drop the rows after ``step`` from every CSV scalar of a run (atomically per file).

    Returns:
        The files that lost rows.
    """
    folder = Path(run_dir) / LOG_DIR / "scalars"
    changed = []
    for path in sorted(folder.glob("**/*.csv")) if folder.is_dir() else []:
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if not _row_after(line, step)]
        if len(kept) != len(lines):
            atomic_write_text(path, "".join(kept))
            changed.append(path)
    return changed


def _row_after(line: str, step: int) -> bool:
    parts = line.split(",")
    try:
        return len(parts) == 2 and int(float(parts[0])) > step
    except ValueError:
        return False


def read_scalar_csv(run_dir: Path, name: str) -> list[tuple[int, float]]:
    """``(step, value)`` rows of a CSV scalar, one per step (a resumed run's rewrite wins)."""
    path = Path(run_dir) / LOG_DIR / "scalars" / f"{name}.csv"
    if not path.is_file():
        return []
    rows: dict[int, float] = {}
    for line in path.read_text().splitlines():
        parts = line.split(",")
        if len(parts) == 2:
            rows[int(float(parts[0]))] = float(parts[1])
    return sorted(rows.items())


#: The scalars an experiment record keeps of its run's training (:func:`training_curves`).
CURVE_SCALARS: tuple[str, ...] = ("loss", "loss_diffusion", "loss_kl", "steps_per_s")


def training_curves(
    run_dir: Path, names: tuple[str, ...] = CURVE_SCALARS, points: int = 40
) -> dict[str, list[list[float]]]:
    """Each logged scalar of ``names`` as at most ``points`` ``[step, value]`` pairs, evenly
    spaced over the run and always with its last row (what a record keeps once the run directory
    is gone: e.g. a VIB's KL over training). Scalars without a CSV log are left out.

    Examples:
        >>> logger = make_logger("csv", Path("/tmp/mmil-doctest-curves"))
        >>> for step in range(1, 101):
        ...     logger.log_scalar("loss_kl", 1.0 / step, step=step)
        >>> flush_logger(logger)
        >>> curve = training_curves(Path("/tmp/mmil-doctest-curves"), ("loss_kl",), 5)["loss_kl"]
        >>> len(curve), curve[-1]
        (5, [100, 0.01])
    """
    out = {}
    for name in names:
        rows = read_scalar_csv(Path(run_dir), name)
        if not rows:
            continue
        stride = max(1, -(-len(rows) // points))
        kept = rows[::stride]
        if kept[-1] != rows[-1]:
            kept = [*kept[: points - 1], rows[-1]]
        out[name] = [[step, value] for step, value in kept]
    return out


def plot_loss(run_dir: Path, name: str = "loss") -> Path | None:
    """Write ``RUN_DIR/loss.png`` from the CSV log (None if nothing was logged yet)."""
    run_dir = Path(run_dir)
    try:
        return plot_runs(
            {run_dir.name: run_dir}, run_dir / LOSS_PLOT, name, f"{run_dir.name}: training {name}"
        )
    except ConfigError:  # nothing logged yet
        return None


def plot_runs(
    runs: dict[str, Path], out: Path, name: str = "loss", title: str | None = None
) -> Path:
    """One PNG with the logged scalar ``name`` of several runs overlaid, ``{label: run dir}``.

    Raises:
        ConfigError: a run has no CSV log of ``name``.
    """
    series = {label: read_scalar_csv(Path(run_dir), name) for label, run_dir in runs.items()}
    for label, rows in series.items():
        if not rows:
            raise ConfigError(f"run {str(runs[label])!r} has no CSV log of {name!r}")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    for label, rows in series.items():
        steps, values = zip(*rows)
        ax.plot(steps, values, lw=1.2, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("gradient step")
    ax.set_ylabel(name)
    ax.set_title(title or f"training {name}")
    ax.grid(alpha=0.3)
    if len(runs) > 1:
        ax.legend()
    fig.tight_layout()
    atomic_write(out, lambda handle: fig.savefig(handle, format="png"))
    plt.close(fig)
    return Path(out)


class LossPlotHook:
    """Trainer hook that redraws the loss PNG at each checkpoint and at the end."""

    def on_checkpoint(self, trainer, path: Path) -> None:  # noqa: ANN001 - Trainer is circular
        plot_loss(trainer.run_dir)

    def on_end(self, trainer) -> None:  # noqa: ANN001
        plot_loss(trainer.run_dir)
