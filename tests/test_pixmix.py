"""FractalPixMix: TorchRL transform recipe, masking contract, determinism, backends, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import (
    Bounded,
    Composite,
    LazyTensorStorage,
    ReplayBuffer,
    TensorDictReplayBuffer,
    Unbounded,
)
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from mmil.errors import ConfigError, TransformInputError
from mmil.keys import CAMERAS, gt_mask_key, mask_key, rgb_key
from mmil.transforms import FractalBank, FractalPixMix, generate_fractals
from mmil.transforms.augment.pixmix_kernel import kernel_available

H, W = 12, 16
BANK = FractalBank.from_images(generate_fractals(6, 32, seed=0))
BACKENDS = ["torch", *(["kernel"] if kernel_available() else [])]


def make_batch(batch: tuple[int, ...], seed: int = 0, h: int = H, w: int = W) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(batch_size=batch)
    for cam in CAMERAS:
        td[rgb_key(cam)] = torch.randint(0, 256, (*batch, 3, h, w), dtype=torch.uint8, generator=g)
        mask = torch.zeros(*batch, 1, h, w, dtype=torch.bool)
        mask[..., 3:8, 4:10] = True
        td[mask_key(cam)] = mask
    td["untouched"] = torch.arange(int(torch.tensor(batch).prod())).view(batch).float()
    return td


def make_transform(**kwargs) -> FractalPixMix:
    kwargs.setdefault("seed", 0)
    return FractalPixMix(fractals=BANK.images, **kwargs)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("batch", [(4,), (2, 3), (2, 2, 2)])
def test_task_pixels_bit_exact_and_others_changed(batch, backend):
    td = make_batch(batch)
    before = td.clone()
    out = make_transform(backend=backend)(td)
    for cam in CAMERAS:
        image, orig = out[rgb_key(cam)], before[rgb_key(cam)]
        task = td[mask_key(cam)].expand_as(image)
        assert image.dtype == torch.uint8 and image.shape == orig.shape
        assert torch.equal(image[task], orig[task])
        assert (image[~task] != orig[~task]).float().mean() > 0.3
    assert torch.equal(out["untouched"], before["untouched"])


@pytest.mark.parametrize("backend", BACKENDS)
def test_task_region_rewrites_the_task_pixels_and_keeps_the_rest_and_the_keep_mask(backend):
    td = make_batch((4,))
    for cam in CAMERAS:  # a keep mask overlapping the task mask's left columns
        keep = torch.zeros(4, 1, H, W, dtype=torch.bool)
        keep[..., :, 2:6] = True
        td[(*rgb_key(cam)[:-1], "robot_mask")] = keep
    before = td.clone()
    keep_keys = [(*rgb_key(cam)[:-1], "robot_mask") for cam in CAMERAS]
    out = make_transform(backend=backend, region="task", keep_keys=keep_keys)(td)
    for cam in CAMERAS:
        image, orig = out[rgb_key(cam)], before[rgb_key(cam)]
        task = td[mask_key(cam)].expand_as(image)
        keep = td[(*rgb_key(cam)[:-1], "robot_mask")].expand_as(image)
        assert torch.equal(image[~task | keep], orig[~task | keep])
        assert (image[task & ~keep] != orig[task & ~keep]).float().mean() > 0.3


def test_an_unknown_region_is_refused_with_the_choices():
    with pytest.raises(ConfigError, match=r"'object'.*background, task|background.*task"):
        make_transform(region="object")


@pytest.mark.parametrize("backend", BACKENDS)
def test_same_seed_gives_same_images_and_different_seed_differs(backend):
    a = make_transform(seed=3, backend=backend)(make_batch((5,)))
    b = make_transform(seed=3, backend=backend)(make_batch((5,)))
    c = make_transform(seed=4, backend=backend)(make_batch((5,)))
    key = rgb_key(CAMERAS[0])
    assert torch.equal(a[key], b[key])
    assert not torch.equal(a[key], c[key])


@pytest.mark.skipif(not kernel_available(), reason="no C compiler")
def test_kernel_and_torch_backends_agree_within_one_level():
    a = make_transform(seed=7, backend="kernel")(make_batch((16,), h=24, w=32))
    b = make_transform(seed=7, backend="torch")(make_batch((16,), h=24, w=32))
    diff = (a[rgb_key("head")].int() - b[rgb_key("head")].int()).abs()
    assert diff.max() <= 1 and (diff > 0).float().mean() < 1e-3


def test_disabled_kernel_falls_back_to_torch_and_forcing_it_raises(monkeypatch):
    monkeypatch.setenv("MMIL_PIXMIX_NO_KERNEL", "1")
    td = make_batch((3,))
    before = td.clone()
    out = make_transform(backend="auto")(td)
    task = before[mask_key("head")].expand(-1, 3, -1, -1)
    assert torch.equal(out[rgb_key("head")][task], before[rgb_key("head")][task])
    with pytest.raises(ConfigError, match="backend 'kernel'"):
        make_transform(backend="kernel")(make_batch((3,)))


def test_p_zero_leaves_images_unchanged_and_k_zero_still_augments():
    td = make_batch((6,))
    before = td.clone()
    assert torch.equal(make_transform(p=0.0)(td.clone())[rgb_key("head")], before[rgb_key("head")])
    out = make_transform(k=0, start_augment_p=1.0)(td.clone())
    assert not torch.equal(out[rgb_key("head")], before[rgb_key("head")])


def test_out_keys_keep_source_and_nested_custom_mask_keys():
    td = TensorDict({("a", "b", "img"): torch.full((3, 3, H, W), 100, dtype=torch.uint8),
                     ("a", "b", "m"): torch.zeros(3, 1, H, W, dtype=torch.bool)}, [3])  # fmt: skip
    t = make_transform(in_keys=[("a", "b", "img")], out_keys=[("a", "b", "aug")],
                       mask_keys=[("a", "b", "m")])  # fmt: skip
    out = t(td)
    assert torch.equal(out["a", "b", "img"], torch.full((3, 3, H, W), 100, dtype=torch.uint8))
    assert not torch.equal(out["a", "b", "aug"], out["a", "b", "img"])


def test_keep_keys_also_keep_their_pixels_bit_exact():
    td = make_batch((4,))
    robot = torch.zeros(4, 1, H, W, dtype=torch.bool)
    robot[..., 9:, :5] = True
    td["robot"] = robot
    before = td.clone()
    t = make_transform(in_keys=[rgb_key("head")], mask_keys=[mask_key("head")],
                       keep_keys=["robot"])  # fmt: skip
    image, orig = t(td)[rgb_key("head")], before[rgb_key("head")]
    kept = (before[mask_key("head")] | robot).expand_as(image)
    assert torch.equal(image[kept], orig[kept])
    assert (image[~kept] != orig[~kept]).float().mean() > 0.3
    # Without the keep key the robot pixels are augmented like any other background.
    plain = make_transform(in_keys=[rgb_key("head")])(before.clone())[rgb_key("head")]
    assert not torch.equal(plain[robot.expand_as(plain)], orig[robot.expand_as(orig)])


def test_keep_keys_need_one_per_image_and_a_matching_mask():
    with pytest.raises(ConfigError, match="1 keep_keys"):
        make_transform(keep_keys=["robot"])
    td = make_batch((2,))
    td["robot"] = torch.zeros(2, 1, H + 1, W, dtype=torch.bool)
    t = make_transform(in_keys=[rgb_key("head")], keep_keys=["robot"])
    with pytest.raises(TransformInputError, match="robot"):
        t(td)


def test_inside_compose():
    td = make_batch((3,))
    before = td.clone()
    t = Compose(
        make_transform(in_keys=[rgb_key("head")]), make_transform(in_keys=[rgb_key("in_hand")])
    )
    out = t(td)
    for cam in CAMERAS:
        assert not torch.equal(out[rgb_key(cam)], before[rgb_key(cam)])


@pytest.mark.parametrize("rb_class", [ReplayBuffer, TensorDictReplayBuffer])
def test_replay_buffer_augments_at_sample_time_without_touching_storage(rb_class):
    rb = rb_class(storage=LazyTensorStorage(16), transform=make_transform(), batch_size=4)
    data = make_batch((16,))
    rb.extend(data.clone())
    sample, info = rb.sample(return_info=True)
    assert torch.equal(rb.storage[:][rgb_key("head")], data[rgb_key("head")])
    orig = data[rgb_key("head")][torch.as_tensor(info["index"])]
    task = sample[mask_key("head")].expand(-1, 3, -1, -1)
    assert sample[rgb_key("head")].shape == (4, 3, H, W)
    assert torch.equal(sample[rgb_key("head")][task], orig[task])
    assert not torch.equal(sample[rgb_key("head")], orig)


class ImageMaskEnv(EnvBase):
    """Tiny env emitting two cameras' images and masks (the real env need not be present)."""

    def __init__(self):
        super().__init__(batch_size=[])
        spec = {}
        for cam in CAMERAS:
            spec[rgb_key(cam)] = Bounded(0, 255, (3, H, W), dtype=torch.uint8)
            spec[mask_key(cam)] = Bounded(0, 1, (1, H, W), dtype=torch.bool)
        self.observation_spec = Composite(spec)
        self.action_spec = Bounded(-1, 1, (1,))
        self.reward_spec = Unbounded((1,))

    def _obs(self) -> TensorDict:
        td = TensorDict(batch_size=[])
        for cam in CAMERAS:
            td[rgb_key(cam)] = torch.randint(0, 256, (3, H, W), dtype=torch.uint8)
            mask = torch.zeros(1, H, W, dtype=torch.bool)
            mask[:, 2:6, 2:6] = True
            td[mask_key(cam)] = mask
        return td

    def _reset(self, tensordict=None):
        return self._obs().update({"done": torch.zeros(1, dtype=torch.bool),
                                   "terminated": torch.zeros(1, dtype=torch.bool)})  # fmt: skip

    def _step(self, tensordict):
        return self._obs().update({"reward": torch.zeros(1), "done": torch.zeros(1, dtype=torch.bool),
                                   "terminated": torch.zeros(1, dtype=torch.bool)})  # fmt: skip

    def _set_seed(self, seed):
        torch.manual_seed(seed or 0)


def test_transformed_env_specs_unchanged_and_check_env_specs_passes():
    base = ImageMaskEnv()
    env = TransformedEnv(base, make_transform())
    assert env.observation_spec == base.observation_spec
    check_env_specs(env)
    rollout = env.rollout(3)
    assert rollout[rgb_key("head")].shape == (3, 3, H, W)


def test_real_env_with_ground_truth_mask_keys():
    envs = pytest.importorskip("mmil.envs")
    env = envs.make_env("pick_bottle_from_shelf", seed=0, image_size=(24, 32))
    keys = [rgb_key(cam) for cam in CAMERAS]
    env = env.append_transform(
        make_transform(in_keys=keys, mask_keys=[gt_mask_key(cam) for cam in CAMERAS])
    )
    td = env.reset()
    check_env_specs(env)
    assert td[rgb_key("head")].dtype == torch.uint8


def test_raises_if_mask_shape_differs_from_image():
    td = make_batch((2,))
    td[mask_key("head")] = torch.zeros(2, 1, H, W + 1, dtype=torch.bool)
    with pytest.raises(TransformInputError, match=r"mask .*head.*expected bool"):
        make_transform()(td)


def test_raises_if_mask_key_missing():
    td = make_batch((2,))
    del td[mask_key("in_hand")]
    with pytest.raises(TransformInputError, match=r"mask key .*in_hand.*missing"):
        make_transform()(td)


def test_raises_if_image_is_float():
    td = make_batch((2,))
    td[rgb_key("head")] = td[rgb_key("head")].float() / 255
    with pytest.raises(TransformInputError, match=r"torch.float32.*expected uint8"):
        make_transform()(td)


@pytest.mark.parametrize("bad", [{"k": 9}, {"p": 1.5}, {"beta": 0.0}, {"backend": "cuda"}])
def test_raises_on_bad_parameters(bad):
    with pytest.raises(ConfigError):
        make_transform(**bad)


@pytest.mark.parametrize("backend", BACKENDS)
def test_frames_of_a_window_share_the_plan_with_sample_dims(backend):
    td = make_batch((4, 2))
    for cam in CAMERAS:  # both frames of every window show the same picture
        td[rgb_key(cam)][:, 1] = td[rgb_key(cam)][:, 0]
    shared = make_transform(backend=backend, sample_dims=1)(td.clone())
    independent = make_transform(backend=backend)(td.clone())
    key = rgb_key(CAMERAS[0])
    assert torch.equal(shared[key][:, 0], shared[key][:, 1])
    assert not torch.equal(shared[key][0, 0], shared[key][1, 0])  # samples still differ
    assert not torch.equal(independent[key][:, 0], independent[key][:, 1])


def test_one_group_per_image_draws_what_no_groups_draws():
    from mmil.transforms.augment.pixmix import fractal_pixmix

    td = make_batch((6,))
    image, mask = td[rgb_key("head")], td[mask_key("head")]
    fractals = BANK.resized(H, W, image.device)
    a = fractal_pixmix(image, mask, fractals, torch.Generator().manual_seed(1), backend="torch")
    b = fractal_pixmix(
        image, mask, fractals, torch.Generator().manual_seed(1), backend="torch",
        groups=torch.arange(6),
    )  # fmt: skip
    assert torch.equal(a, b)
    with pytest.raises(ConfigError, match="groups must be int64"):
        fractal_pixmix(image, mask, fractals, torch.Generator(), groups=torch.zeros(5).long())
    with pytest.raises(ConfigError, match="sample_dims"):
        make_transform(sample_dims=-1)
    with pytest.raises(TransformInputError, match="sample_dims=2"):
        make_transform(sample_dims=2)(make_batch((3,)))


@pytest.mark.parametrize(
    ("bank", "match"),
    [
        (torch.rand(4, 3, 8, 8), r"got dtype torch.float32 \(scale a \[0, 1\] float bank by 255"),
        (torch.zeros(4, 1, 8, 8, dtype=torch.uint8), r"got shape \[4, 1, 8, 8\]"),
        (torch.zeros(0, 3, 8, 8, dtype=torch.uint8), r"got an empty bank of shape \[0, 3, 8, 8\]"),
        (torch.zeros(2, 3, 0, 0, dtype=torch.uint8), r"got an empty bank"),
        (np.zeros((2, 3, 8, 8), np.uint8), r"got a ndarray"),
    ],
)
def test_a_users_mixing_pictures_are_checked_instead_of_mixing_black_or_reading_past_them(
    bank, match
):
    with pytest.raises(TransformInputError, match=match):
        FractalPixMix(in_keys=[("observation", "head", "rgb")], fractals=bank)
