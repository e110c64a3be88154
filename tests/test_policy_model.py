"""DiffusionPolicy: shapes for every method and view subset, attention, VIB, sampling, loss."""

import itertools

import pytest
import torch
from torchrl.objectives import LossModule

from mmil.errors import ConfigError, PolicyInputError
from mmil.keys import ACTION, CAMERAS, PROPRIO, rgb_key
from mmil.policies import (
    METHODS,
    DiffusionLoss,
    DiffusionPolicy,
    Normalizer,
    PolicyConfig,
    random_batch,
)

VIEW_SUBSETS = [("head",), ("in_hand",), CAMERAS]


def _valid_combinations():
    for method, views in itertools.product(METHODS, VIEW_SUBSETS):
        try:
            yield PolicyConfig.preset("smoke", method=method, views=views, proprio_dim=3)
        except ConfigError:
            continue  # e.g. vib_h without the in-hand camera


@pytest.mark.parametrize("cfg", list(_valid_combinations()), ids=lambda c: f"{c.method}-{c.views}")
def test_every_method_and_view_subset_gives_loss_and_chunk_shapes(cfg):
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg)
    batch = random_batch(cfg, 3)
    losses = policy.compute_loss(batch)
    assert set(losses.keys()) == {"loss", "loss_diffusion", "loss_kl"}
    assert all(v.shape == () and torch.isfinite(v) for v in losses.values())
    chunk = policy.eval().predict_action_chunk(batch)
    assert chunk.shape == (3, cfg.horizon, 7)
    assert set(policy.last_attention) == set(cfg.attention_views)


def test_vib_methods_place_the_bottleneck_on_the_named_camera():
    def vib_cams(method):
        policy = DiffusionPolicy(PolicyConfig.preset("smoke", method=method))
        return {cam for cam, enc in policy.encoders.items() if enc.vib is not None}

    assert vib_cams("vib_h") == {"in_hand"}
    assert vib_cams("vib_f") == {"head"}
    assert vib_cams("vib_hf") == {"head", "in_hand"}
    assert vib_cams("original") == vib_cams("am") == set()


def test_each_camera_owns_its_encoder():
    policy = DiffusionPolicy(PolicyConfig.preset("smoke", method="am"))
    head, hand = (set(map(id, policy.encoders[c].parameters())) for c in CAMERAS)
    assert head and not head & hand


def test_gradients_reach_the_attention_block():
    cfg = PolicyConfig.preset("smoke", method="am")
    policy = DiffusionPolicy(cfg)
    policy.compute_loss(random_batch(cfg, 2))["loss"].backward()
    for cam in CAMERAS:
        attention = policy.encoders[cam].attention
        for param in attention.parameters():
            assert param.grad is not None and param.grad.abs().sum() > 0


def test_attention_maps_are_in_unit_interval_with_one_channel_per_view():
    cfg = PolicyConfig.preset("smoke", method="am")
    policy = DiffusionPolicy(cfg).eval()
    obs = random_batch(cfg, 2, with_action=False)
    chunk = policy.predict_action_chunk(obs, torch.Generator().manual_seed(0))
    assert chunk.shape == (2, cfg.horizon, 7)
    for cam in CAMERAS:
        maps = policy.last_attention[cam]
        assert maps.shape == (2, 1, 3, 4)  # smoke CNN: 24x32 with strides 2, 2, 2, 1
        assert maps.min() >= 0 and maps.max() <= 1


def test_attention_block_multiplies_the_feature_by_its_map():
    from mmil.policies import SpatialAttention

    block = SpatialAttention(8)
    feature = torch.randn(2, 8, 5, 6)
    out, weights = block(feature)
    torch.testing.assert_close(out, feature * weights)


def _vib_policy(beta):
    torch.manual_seed(0)
    return DiffusionPolicy(PolicyConfig.preset("smoke", method="vib_hf", vib_beta=beta))


def test_kl_is_positive_and_enters_the_loss_times_beta():
    cfg = PolicyConfig.preset("smoke", method="vib_hf")
    batch = random_batch(cfg, 4)
    reference = _vib_policy(1.0).state_dict()
    for beta in (0.0, 1.0, 3.0):
        policy = _vib_policy(beta)
        policy.load_state_dict(reference)
        out = policy.compute_loss(batch, torch.Generator().manual_seed(5))
        assert out["loss_kl"] > 0
        torch.testing.assert_close(out["loss"], out["loss_diffusion"] + beta * out["loss_kl"])


def test_the_kl_weight_scales_beta_and_leaves_the_reported_kl_alone():
    cfg = PolicyConfig.preset("smoke", method="vib_hf")
    batch = random_batch(cfg, 4)
    policy = _vib_policy(2.0)
    outs = {}
    for weight in (0.0, 0.25, 1.0):
        torch.manual_seed(1)  # the VIBs' latent draws
        outs[weight] = policy.compute_loss(batch, torch.Generator().manual_seed(5), weight)
    torch.testing.assert_close(outs[0.0]["loss"], outs[0.0]["loss_diffusion"])
    torch.testing.assert_close(outs[0.25]["loss_kl"], outs[1.0]["loss_kl"])
    for weight, out in outs.items():
        torch.testing.assert_close(
            out["loss"], out["loss_diffusion"] + weight * 2.0 * out["loss_kl"]
        )


def test_training_with_larger_beta_shrinks_the_kl():
    cfg = PolicyConfig.preset("smoke", method="vib_hf")
    batch = random_batch(cfg, 8)
    kls = {}
    for beta in (0.0, 10.0):
        policy = _vib_policy(beta)
        opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
        for _ in range(15):
            loss = policy.compute_loss(batch)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
        kls[beta] = policy.compute_loss(batch)["loss_kl"].item()
    assert kls[10.0] < 0.5 * kls[0.0]


def test_vib_samples_in_training_and_uses_its_mean_in_eval():
    cfg = PolicyConfig.preset("smoke", method="vib_f")
    policy = DiffusionPolicy(cfg)
    batch = random_batch(cfg, 2)
    policy.train()
    assert not torch.equal(policy.encode(batch).global_cond, policy.encode(batch).global_cond)
    policy.eval()
    assert torch.equal(policy.encode(batch).global_cond, policy.encode(batch).global_cond)


def test_ddim_sampling_is_deterministic_under_a_fixed_generator():
    cfg = PolicyConfig.preset("smoke")
    policy = DiffusionPolicy(cfg).eval()
    obs = random_batch(cfg, 2, with_action=False)
    a = policy.predict_action_chunk(obs, torch.Generator().manual_seed(7))
    b = policy.predict_action_chunk(obs, torch.Generator().manual_seed(7))
    c = policy.predict_action_chunk(obs, torch.Generator().manual_seed(8))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_ddpm_sampler_gives_the_same_shape():
    cfg = PolicyConfig.preset("smoke", num_train_timesteps=10)
    policy = DiffusionPolicy(cfg).eval()
    obs = random_batch(cfg, 2, with_action=False)
    chunk = policy.predict_action_chunk(obs, torch.Generator().manual_seed(0), sampler="ddpm")
    assert chunk.shape == (2, cfg.horizon, 7)
    with pytest.raises(ConfigError, match="unknown sampler 'heun'"):
        policy.predict_action_chunk(obs, sampler="heun")
    with pytest.raises(ConfigError, match="sampler 'euler' does not fit the diffusion head"):
        policy.predict_action_chunk(obs, sampler="euler")


def test_chunks_are_unnormalised_into_the_fitted_action_range():
    cfg = PolicyConfig.preset("smoke", proprio_dim=3)
    actions = torch.rand(50, 7) * 0.1 + 5.0
    policy = DiffusionPolicy(cfg, Normalizer.fit(actions, torch.rand(50, 3))).eval()
    chunk = policy.predict_action_chunk(random_batch(cfg, 2, with_action=False))
    # clip_sample bounds the normalised chunk to [-1, 1], i.e. the demo range.
    assert chunk.min() >= actions.min() - 1e-5 and chunk.max() <= actions.max() + 1e-5


def test_one_observation_step_is_supported():
    cfg = PolicyConfig.preset("smoke", n_obs_steps=1, n_action_steps=8)
    policy = DiffusionPolicy(cfg)
    assert policy.compute_loss(random_batch(cfg, 2))["loss"].isfinite()
    assert policy.eval().predict_action_chunk(random_batch(cfg, 2)).shape == (2, 8, 7)


def test_longer_observation_histories_use_their_last_steps():
    cfg = PolicyConfig.preset("smoke")
    policy = DiffusionPolicy(cfg).eval()
    long = random_batch(cfg, 2, n_steps=5, with_action=False)
    short = long.apply(lambda x: x[:, -2:])
    torch.testing.assert_close(policy.encode(long).global_cond, policy.encode(short).global_cond)


def test_raises_on_missing_keys_or_wrong_shapes():
    cfg = PolicyConfig.preset("smoke")
    policy = DiffusionPolicy(cfg)
    batch = random_batch(cfg, 2)
    with pytest.raises(PolicyInputError, match="lacks keys"):
        policy.compute_loss(batch.exclude(rgb_key("head")))
    with pytest.raises(PolicyInputError, match="must have shape"):
        policy.compute_loss(
            batch.apply(lambda x: x, batch_size=[2]).set(PROPRIO, torch.zeros(2, 2, 9))
        )
    with pytest.raises(PolicyInputError, match="'action' must have shape"):
        policy.compute_loss(batch.set(ACTION, torch.zeros(2, 5, 7)))


def test_forward_is_the_training_loss():
    cfg = PolicyConfig.preset("smoke")
    policy = DiffusionPolicy(cfg)
    batch = random_batch(cfg, 2)
    out = policy(batch)
    ref = policy.compute_loss(batch, torch.Generator())  # fresh generator: different noise
    assert set(out.keys()) == set(ref.keys())
    assert out["loss"].requires_grad


def test_raises_if_normalizer_dims_differ_from_config():
    with pytest.raises(ConfigError, match="normalizer dims"):
        DiffusionPolicy(PolicyConfig.preset("smoke", proprio_dim=3), Normalizer(7, 4))


def test_diffusion_loss_is_a_torchrl_loss_module_matching_compute_loss():
    cfg = PolicyConfig.preset("smoke", method="vib_h")
    policy = DiffusionPolicy(cfg)
    loss_fn = DiffusionLoss(policy)
    assert isinstance(loss_fn, LossModule)
    assert set(loss_fn.in_keys) == {rgb_key("head"), rgb_key("in_hand"), PROPRIO, ACTION}
    batch = random_batch(cfg, 2)
    torch.manual_seed(1)
    out = loss_fn(batch)
    torch.manual_seed(1)
    torch.testing.assert_close(out["loss"], policy.compute_loss(batch)["loss"])
    out["loss"].backward()
    assert all(p.grad is not None for p in policy.unet.parameters())
    assert {id(p) for p in loss_fn.parameters()} == {id(p) for p in policy.parameters()}


def _eval_loss(policy, batch):
    with torch.no_grad():
        gens = [torch.Generator().manual_seed(i) for i in range(8)]
        return sum(policy.compute_loss(batch, g)["loss"].item() for g in gens) / len(gens)


def _overfit(steps, copies=8):
    torch.manual_seed(0)
    cfg = PolicyConfig.preset("smoke", method="am", proprio_dim=4)
    windows = random_batch(cfg, 4, seed=1)
    # Smooth per-window ramps, as real action chunks are, rather than white noise.
    gen = torch.Generator().manual_seed(2)
    ramp = torch.linspace(-1, 1, cfg.horizon)[None, :, None]
    windows[ACTION] = torch.rand(4, 1, 7, generator=gen) * ramp + torch.rand(4, 1, 7, generator=gen)
    norm = Normalizer.fit(windows[ACTION].flatten(0, 1), windows[PROPRIO].flatten(0, 1))
    policy = DiffusionPolicy(cfg, norm)
    opt = torch.optim.AdamW(policy.parameters(), lr=2e-3)
    repeated = windows.expand(copies, 4).reshape(4 * copies)
    before = _eval_loss(policy, windows)
    for _ in range(steps):
        loss = policy.compute_loss(repeated)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    return before, _eval_loss(policy, windows)


def test_a_few_steps_lower_the_loss():
    before, after = _overfit(10, copies=1)
    assert after < 0.9 * before


@pytest.mark.slow
def test_overfits_a_handful_of_windows_by_more_than_ten_times():
    before, after = _overfit(300)
    assert after < before / 10


def test_sampling_with_all_steps_conditioned_at_once_matches_step_by_step_unet_calls():
    cfg = PolicyConfig.preset("smoke", proprio_dim=3)
    policy = DiffusionPolicy(cfg).eval()
    cond = policy.encode(random_batch(cfg, 2, with_action=False)).global_cond
    got = policy.sample(cond, torch.Generator().manual_seed(3))
    x = torch.randn(2, cfg.horizon, 7, generator=torch.Generator().manual_seed(3))
    steps = policy.scheduler.ddim_timesteps(cfg.num_inference_steps).tolist()
    with torch.no_grad():
        for t, prev in zip(steps, [*steps[1:], -1]):
            eps = policy.unet(x, torch.tensor(t), cond)
            x = policy.scheduler.ddim_step(eps, t, prev, x)
    torch.testing.assert_close(got, x, rtol=1e-4, atol=1e-5)


def test_networks_cast_to_bf16_give_float32_chunks_close_to_fp32():
    cfg = PolicyConfig.preset("smoke", method="am", proprio_dim=3)
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg).eval()
    obs = random_batch(cfg, 2, with_action=False)
    fp32 = policy.predict_action_chunk(obs, torch.Generator().manual_seed(0))
    policy.to_compute_dtype(torch.bfloat16)
    assert policy.compute_dtype == torch.bfloat16
    assert policy.scheduler.alphas_cumprod.dtype == torch.float64  # DDIM arithmetic untouched
    bf16 = policy.predict_action_chunk(obs, torch.Generator().manual_seed(0))
    assert bf16.dtype == torch.float32 and policy.last_attention["head"].dtype == torch.float32
    assert (bf16 - fp32).abs().max() < 0.1 * (fp32.abs().max() + 1e-3)
    assert not torch.equal(bf16, fp32)


@pytest.mark.parametrize("sampler", ["ddim", "dpm"])
@pytest.mark.parametrize("num_steps", [2, 8])
def test_samplers_recover_the_clean_sample_given_the_exact_noise(sampler, num_steps):
    """With an oracle noise predictor (one known clean sample) every sampler ends on it."""
    from mmil.policies import NoiseScheduler

    sched = NoiseScheduler(100, clip_sample=False)
    clean = torch.linspace(-0.8, 0.8, 14).view(1, 2, 7)
    x = torch.randn(1, 2, 7, generator=torch.Generator().manual_seed(0))
    steps = sched.ddim_timesteps(num_steps).tolist()
    previous = None
    for t, prev_t in zip(steps, [*steps[1:], -1]):
        abar = sched.alphas_cumprod[t].float()
        eps = (x - abar.sqrt() * clean) / (1 - abar).sqrt()
        if sampler == "dpm":
            x, previous = sched.dpm_solver_step(eps, t, prev_t, x, previous)
        else:
            x = sched.ddim_step(eps, t, prev_t, x)
    torch.testing.assert_close(x, clean, atol=1e-4, rtol=1e-4)


def test_dpm_sampler_is_deterministic_and_differs_from_ddim():
    cfg = PolicyConfig.preset("smoke", proprio_dim=3, sampler="dpm")
    policy = DiffusionPolicy(cfg).eval()
    obs = random_batch(cfg, 2, with_action=False)
    a = policy.predict_action_chunk(obs, torch.Generator().manual_seed(1))
    b = policy.predict_action_chunk(obs, torch.Generator().manual_seed(1))
    ddim = policy.predict_action_chunk(obs, torch.Generator().manual_seed(1), sampler="ddim")
    assert torch.equal(a, b) and torch.isfinite(a).all()
    assert not torch.equal(a, ddim)
    with pytest.raises(
        ConfigError, match="unknown sampler .heun.. Valid choices: ddim, dpm, ddpm, euler"
    ):
        PolicyConfig.preset("smoke", sampler="heun")


def test_the_resnet_trunk_runs_channels_last_with_the_features_and_weights_of_nchw():
    from mmil.policies import ViewEncoder

    torch.manual_seed(0)
    cfg = PolicyConfig.preset("smoke", encoder="resnet18_gn", image_shape=(32, 40))
    encoder = ViewEncoder(cfg, attention=False, vib=False).eval()
    conv = encoder.trunk[0].weight
    assert encoder.channels_last and conv.is_contiguous(memory_format=torch.channels_last)
    plain = ViewEncoder(cfg, attention=False, vib=False).eval()
    plain.load_state_dict(encoder.state_dict())  # same names and shapes: saved policies load
    plain.channels_last = False
    plain.trunk.to(memory_format=torch.contiguous_format)
    image = torch.rand(2, 3, 32, 40) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(
            encoder(image).feature, plain(image).feature, atol=1e-4, rtol=1e-4
        )
    small = ViewEncoder(PolicyConfig.preset("smoke"), attention=False, vib=False)
    assert not small.channels_last
