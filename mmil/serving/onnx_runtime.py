"""Run an ONNX-exported policy with onnxruntime and numpy: no torch on the robot.

:class:`OnnxPolicy` loads a folder written by ``python -m mmil.export onnx`` and predicts action
chunks: the encoder and FiLM graphs once, then the denoiser graph once per step inside a numpy sampler
loop (DDIM, DPM-Solver++(2M), or Euler for the flow head). The loop restates
:class:`mmil.policies.scheduler.NoiseScheduler`'s ``ddim_step`` and ``dpm_solver_step`` and
:class:`mmil.policies.flow.FlowMatching`'s ``euler_step`` in numpy because the robot side has no
torch; the export checks the two against each other (``check.json``) and so do the tests.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mmil.errors import CheckpointError, MissingDependencyError, PolicyInputError

#: Format of an export's ``policy.json`` (this runtime refuses others).
EXPORT_FORMAT = "mmil-onnx-policy"
#: 2: ``films.onnx`` takes float32 timesteps (the flow head's scaled times), ``time_scale``.
EXPORT_VERSION = 2


def _ort() -> Any:
    try:
        import onnxruntime
    except ImportError as exc:
        raise MissingDependencyError(
            "running an ONNX export needs onnxruntime: pip install onnxruntime numpy"
        ) from exc
    return onnxruntime


class OnnxPolicy:
    """An exported policy (see the module docstring).

    Args:
        folder: the export folder (``encoder.onnx``, ``denoiser.onnx``, ``policy.json``).
        threads: onnxruntime intra-op threads (0: its default, one per core). 1 by default: a
            batch-1 chunk's operations are too small to share (``benchmarks/onnx_chunk.py``
            measured 40 ms at 1 thread and 80 ms at 2 for the cpu preset on a 2-core CPU).

    Examples:
        >>> policy = OnnxPolicy("exports/pick")                         # doctest: +SKIP
        >>> chunk = policy.predict_action_chunk(images, proprio, noise)  # doctest: +SKIP
    """

    def __init__(self, folder: str | Path, threads: int = 1) -> None:
        folder = Path(folder)
        meta_path = folder / "policy.json"
        if not meta_path.is_file():
            raise CheckpointError(
                f"{str(folder)!r} is not an ONNX export: it has no policy.json (write one with "
                "python -m mmil.export onnx RUN_DIR --out DIR)"
            )
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != EXPORT_FORMAT or meta.get("version") != EXPORT_VERSION:
            raise CheckpointError(
                f"{str(meta_path)!r} has format {meta.get('format')!r} version "
                f"{meta.get('version')!r}; this code reads {EXPORT_FORMAT!r} {EXPORT_VERSION}"
            )
        ort = _ort()
        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = threads
        providers = ["CPUExecutionProvider"]
        self.encoder = ort.InferenceSession(
            str(folder / "encoder.onnx"), options, providers=providers
        )
        self.films = ort.InferenceSession(str(folder / "films.onnx"), options, providers=providers)
        self.denoiser = ort.InferenceSession(
            str(folder / "denoiser.onnx"), options, providers=providers
        )
        self.film_names = [o.name for o in self.films.get_outputs()]
        self.meta = meta
        cfg = meta["config"]
        self.cameras: list[str] = list(meta["cameras"])
        self.n_obs_steps = int(cfg["n_obs_steps"])
        self.horizon, self.action_dim = int(cfg["horizon"]), int(cfg["action_dim"])
        self.proprio_dim = int(cfg["proprio_dim"])
        self.image_shape = tuple(cfg["image_shape"])
        self.sampler: str = meta["sampler"]
        self.timesteps: list[float] = [float(t) for t in meta["timesteps"]]
        self.time_scale = float(meta["time_scale"])
        # As the torch scheduler: alpha_bar in float64, cast to the sample's float32 when used.
        self._abar = np.concatenate([[1.0], np.asarray(meta["alphas_cumprod"], np.float64)])
        self.clip = (bool(meta["clip_sample"]), float(meta["clip_range"]))
        self.action_scale = np.asarray(meta["action_scale"], np.float32)
        self.action_offset = np.asarray(meta["action_offset"], np.float32)

    def abar(self, t: int) -> np.float32:
        """alpha_bar at step ``t`` (-1: 1.0), as float32."""
        return np.float32(self._abar[t + 1])

    def _x0(self, eps: np.ndarray, t: int, sample: np.ndarray) -> np.ndarray:
        abar = self.abar(t)
        x0 = (sample - np.sqrt(np.float32(1) - abar) * eps) / np.sqrt(abar)
        if self.clip[0]:
            x0 = np.clip(x0, -self.clip[1], self.clip[1])
        return x0

    def _log_snr(self, t: int) -> np.float32:
        abar = self.abar(t)
        return np.float32(0.5) * (np.log(abar) - np.log(np.float32(1) - abar))

    def encode(self, images: dict[str, np.ndarray], proprio: np.ndarray) -> np.ndarray:
        """uint8 [B, To, 3, h, w] per camera and float32 [B, To, P] -> global_cond [B, G]."""
        h, w = self.image_shape
        feeds = {}
        batch = proprio.shape[0] if proprio.ndim == 3 else None
        for cam in self.cameras:
            if cam not in images:
                raise PolicyInputError(
                    f"images lack camera {cam!r}. Valid cameras: {', '.join(self.cameras)}"
                )
            image = images[cam]
            if image.dtype != np.uint8 or image.shape != (batch, self.n_obs_steps, 3, h, w):
                raise PolicyInputError(
                    f"images[{cam!r}] is {image.dtype} {list(image.shape)}, the export takes "
                    f"uint8 [B, {self.n_obs_steps}, 3, {h}, {w}]"
                )
            feeds[f"rgb_{cam}"] = image
        if proprio.dtype != np.float32 or proprio.shape[1:] != (self.n_obs_steps, self.proprio_dim):
            raise PolicyInputError(
                f"proprio is {proprio.dtype} {list(proprio.shape)}, the export takes float32 "
                f"[B, {self.n_obs_steps}, {self.proprio_dim}]"
            )
        feeds["proprio"] = proprio
        return self.encoder.run(["global_cond"], feeds)[0]

    def sample(self, global_cond: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """Denoise ``noise`` [B, Tp, A] into normalised actions under the export's sampler."""
        x = noise.astype(np.float32)
        previous: tuple[np.ndarray, int] | None = None
        steps = self.timesteps
        euler = self.sampler == "euler"
        model_steps = np.asarray(steps, np.float32)
        if euler:
            model_steps = model_steps * np.float32(self.time_scale)
        films = self.films.run(
            self.film_names, {"timesteps": model_steps, "global_cond": global_cond}
        )
        if not euler:
            steps = [int(t) for t in steps]
        for i, (t, prev_t) in enumerate(zip(steps, [*steps[1:], -1])):
            feeds = {"sample": x, **{n: f[i] for n, f in zip(self.film_names, films)}}
            eps = self.denoiser.run(["eps"], feeds)[0]
            if euler:  # eps is the flow's velocity; prev_t the next time (-1: t = 1)
                last = prev_t < 0
                x = (x + np.float32((1.0 if last else prev_t) - t) * eps).astype(np.float32)
                if last and self.clip[0]:
                    x = np.clip(x, -self.clip[1], self.clip[1])
            elif self.sampler == "dpm":
                x, previous = self._dpm_step(eps, t, prev_t, x, previous)
            else:
                x0 = self._x0(eps, t, x)
                abar_prev = self.abar(prev_t)
                x = np.sqrt(abar_prev) * x0 + np.sqrt(np.float32(1) - abar_prev) * eps
        return x

    def _dpm_step(
        self,
        eps: np.ndarray,
        t: int,
        prev_t: int,
        sample: np.ndarray,
        previous: tuple[np.ndarray, int] | None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, int]]:
        x0 = self._x0(eps, t, sample)
        if prev_t < 0:
            return x0, (x0, t)
        abar_t, abar_next = self.abar(t), self.abar(prev_t)
        lam_t, lam_next = self._log_snr(t), self._log_snr(prev_t)
        h = lam_next - lam_t
        data = x0
        if previous is not None:
            x0_prev, t_prev = previous
            r = (lam_t - self._log_snr(t_prev)) / h
            data = (1 + 1 / (2 * r)) * x0 - (1 / (2 * r)) * x0_prev
        ratio = np.sqrt((np.float32(1) - abar_next) / (np.float32(1) - abar_t))
        x_next = ratio * sample - np.sqrt(abar_next) * np.expm1(-h) * data
        return x_next.astype(np.float32), (x0, t)

    def predict_action_chunk(
        self, images: dict[str, np.ndarray], proprio: np.ndarray, noise: np.ndarray
    ) -> np.ndarray:
        """Cropped images and proprio of the last To steps + starting noise -> actions [B, Tp, A]
        in the env's units (the torch policy's ``predict_action_chunk`` given the same noise)."""
        expected = (proprio.shape[0], self.horizon, self.action_dim)
        if noise.shape != expected:
            raise PolicyInputError(
                f"noise must have shape {list(expected)}, got {list(noise.shape)}"
            )
        chunk = self.sample(self.encode(images, proprio), noise)
        return (chunk - self.action_offset) / self.action_scale
