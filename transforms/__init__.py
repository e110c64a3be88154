"""(package docstring replaced by its owner)."""

# Task-region masks (detectors, trackers, MaskTracker): owned by the "masks" engineer.
from .detectors import (  # noqa: F401
    COLOR_PRIORS,
    TASK_PROMPTS,
    CameraFrame,
    ColorPromptDetector,
    Detector,
    GroundTruthDetector,
)
from .mask_cache import compute_masks, load_masks, mask_episodes  # noqa: F401
from .mask_tracker import MaskTracker  # noqa: F401
from .trackers import FlowColorTracker, Tracker  # noqa: F401

# Fractal PixMix of non-task regions, augmented dataset, crops: owned by the "pixmix" engineer.
# isort: split
from .augment_ops import OPS as AUGMENT_OPS  # noqa: F401
from .augmented_dataset import SampleAugmentedCopy, augment_dataset, load_augmented  # noqa: F401
from .crop import RandomCrop, make_center_crop  # noqa: F401
from .fractals import FractalBank, generate_fractals  # noqa: F401
from .pixmix import FractalPixMix, fractal_pixmix  # noqa: F401
