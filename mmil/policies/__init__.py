"""Networks of mmil: the multi-view diffusion policy with spatial attention and VIB variants.

Plain ``nn.Module`` cores (encoders, attention, VIB, UNet1D, scheduler or flow matching,
normalizer, policy),
wrapped at the edge for TorchRL: :class:`DiffusionLoss` (a ``LossModule``) and
:class:`ChunkedActor` (a collector policy).

Examples:
    >>> from mmil.policies import PolicyConfig, DiffusionPolicy, ChunkedActor
    >>> policy = DiffusionPolicy(PolicyConfig.preset("smoke", method="am")).eval()
    >>> actor = ChunkedActor(policy, seed=0)
"""

from mmil.policies.actor import ChunkedActor
from mmil.policies.attention import SpatialAttention
from mmil.policies.batch import random_batch
from mmil.policies.config import HEADS, METHODS, PRESETS, PolicyConfig
from mmil.policies.encoders import SmallCNN, SpatialSoftmax, ViewEncoder, resnet18_gn_trunk
from mmil.policies.flow import FlowMatching
from mmil.policies.loss import DiffusionLoss
from mmil.policies.normalizer import Normalizer
from mmil.policies.policy import DiffusionPolicy, Encoded
from mmil.policies.policy_file import load_policy, read_policy, save_policy
from mmil.policies.scheduler import NoiseScheduler
from mmil.policies.unet import ConditionalUnet1D
from mmil.policies.vib import VariationalBottleneck

__all__ = [
    "HEADS",
    "METHODS",
    "PRESETS",
    "ChunkedActor",
    "ConditionalUnet1D",
    "DiffusionLoss",
    "DiffusionPolicy",
    "Encoded",
    "FlowMatching",
    "NoiseScheduler",
    "Normalizer",
    "PolicyConfig",
    "SmallCNN",
    "SpatialAttention",
    "SpatialSoftmax",
    "VariationalBottleneck",
    "ViewEncoder",
    "load_policy",
    "read_policy",
    "random_batch",
    "resnet18_gn_trunk",
    "save_policy",
]
