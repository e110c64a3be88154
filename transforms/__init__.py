"""TorchRL transforms of mmil: task-region masks and fractal PixMix of the non-task regions.

Two subsystems, one folder each (``masks/``, ``augment/``; the shared base classes in
``_base``, the crops in ``crop``):

- masks: :class:`Detector` (t=0 image(s) -> mask; :class:`GroundTruthDetector`,
  :class:`ColorPromptDetector`), :class:`Tracker` (next mask from the previous ones;
  :class:`FlowColorTracker`, optionally with rigid part templates, :mod:`.masks.part_template`), the
  :class:`MaskTracker` transform (episodes or a live env) and :func:`compute_masks` (a demo
  directory's masks, cached beside it);
- augmentation: :func:`generate_fractals` / :class:`FractalBank` (IFS fractals), the
  :class:`FractalPixMix` transform (PixMix of non-task pixels only), :func:`augment_dataset` +
  :class:`SampleAugmentedCopy` (the offline "augmented dataset" mode), :class:`RandomCrop` and
  :func:`make_center_crop`, and (beyond the paper) :class:`MaskedColourShift`, a random hue,
  saturation and brightness map of the non-task pixels after PixMix, and
  :class:`MaskedFill`, which blacks out every pixel outside the task and robot masks (background
  masking in training and at test time, ``--aug mask``);
- test-time interventions: :class:`OccludeCameras`, whole camera images of one colour (a failed
  or covered camera, ``python -m mmil.eval --occlude``).

Examples:
    >>> from mmil.keys import rgb_key
    >>> from mmil.transforms import FractalPixMix
    >>> pixmix = FractalPixMix(in_keys=[rgb_key("head")], num_fractals=8, fractal_size=64, seed=0)
"""

# Task-region masks: detectors, trackers, the MaskTracker transform, the mask cache.
from .masks.detectors import (  # noqa: F401
    COLOR_PRIORS,
    TASK_PROMPTS,
    CameraFrame,
    ColorPromptDetector,
    Detector,
    GroundTruthDetector,
)
from .masks.mask_cache import compute_masks, load_masks, mask_episodes  # noqa: F401
from .masks.mask_tracker import MaskTracker  # noqa: F401
from .masks.sam2_tracker import Sam2Tracker  # noqa: F401
from .masks.trackers import FlowColorTracker, Tracker  # noqa: F401

# Fractal PixMix of non-task regions, the offline augmented dataset, crops.
# isort: split
from ._base import kept_mask  # noqa: F401
from .augment.augment_ops import OPS as AUGMENT_OPS  # noqa: F401
from .augment.augmented_dataset import SampleAugmentedCopy, augment_dataset, load_augmented  # noqa: F401
from .augment.colour_shift import MaskedColourShift, apply_colour_matrices, colour_matrices  # noqa: F401
from .augment.fractals import FractalBank, generate_fractals  # noqa: F401
from .augment.masked_fill import MaskedFill  # noqa: F401
from .augment.pixmix import FractalPixMix, fractal_pixmix  # noqa: F401
from .crop import RandomCrop, make_center_crop  # noqa: F401
from .occlusion import OccludeCameras  # noqa: F401
