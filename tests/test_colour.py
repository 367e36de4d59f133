"""Colour: the frame statistics real and generated frames are compared by (benchmarks._colourstats), the
descriptor's colour weight, and the training's colour jitter."""
import numpy as np
import pytest
import torch

from benchmarks._colourstats import KEYS, frame_stats, summarise
from codebook import augment, train
from codebook.descriptors import load_descriptor, make_descriptor, save_descriptor
from codebook.patches import patch_params
from gen.errors import DescriptorError, InputError
from gen.sensor import gaussian_blur


def _texture(rng, h=240, w=320):
    """(h, w, 3) float32 in [0, 1]: coloured blocks with soft edges, a natural-looking test image."""
    yy, xx = np.mgrid[:h, :w]
    base = np.stack([0.5 + 0.3 * np.sin(xx / 11.0), 0.4 + 0.2 * np.cos(yy / 7.0),
                     0.3 + 0.2 * ((xx // 16 + yy // 16) % 2)], 2)
    return np.clip(base + rng.normal(0, 0.01, base.shape), 0, 1).astype(np.float32)


def test_statistics_follow_known_changes_of_a_frame():
    rng = np.random.default_rng(0)
    img = _texture(rng)
    s = frame_stats(img)
    assert set(KEYS) <= set(s) and s["pixels"] == img.shape[0] * img.shape[1]
    half = frame_stats(img * 0.5)
    assert half["brightness"] == pytest.approx(0.5 * s["brightness"], rel=1e-5)
    assert half["contrast"] == pytest.approx(0.5 * s["contrast"], rel=1e-5)
    assert half["saturation"] == pytest.approx(s["saturation"], abs=1e-4)   # a gain keeps the hue and saturation
    warm = img.copy()
    warm[..., 0] *= 0.8
    assert frame_stats(warm)["wb_r"] == pytest.approx(0.8 * s["wb_r"], rel=1e-5)
    assert frame_stats(warm)["wb_b"] == pytest.approx(s["wb_b"], rel=1e-5)
    grey = np.repeat(img.mean(2, keepdims=True), 3, 2)
    assert frame_stats(grey)["saturation"] == pytest.approx(0.0, abs=1e-6)
    # blur divides the focus measure; the 8-bit code values of uint8 input read as /255
    assert frame_stats(gaussian_blur(img, 1.0))["sharpness"] < 0.5 * s["sharpness"]
    u8 = np.rint(img * 255).astype(np.uint8)
    assert frame_stats(u8)["brightness"] == pytest.approx(s["brightness"], abs=2e-3)


@pytest.mark.parametrize("sigma_dn", [1.0, 3.0])
def test_noise_estimate_recovers_the_added_noise_within_five_percent(sigma_dn):
    """White Gaussian noise of sigma_dn code values on a piecewise-flat frame and on a flat one:
    Immerkaer's estimate over the flattest half is unbiased for it."""
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[:240, :320]
    flat = np.full((240, 320), 0.5)
    blocks = 0.3 + 0.4 * ((np.sin(xx / 7.0) * np.sin(yy / 9.0)) > 0)
    for base in (flat, blocks):
        img = base + rng.normal(0, sigma_dn / 255, base.shape)
        est = frame_stats(np.repeat(img[..., None], 3, 2).astype(np.float32))["noise_dn"]
        assert est == pytest.approx(sigma_dn, rel=0.05)


def test_masked_statistics_see_only_the_mask_and_bad_masks_are_named():
    img = np.zeros((100, 120, 3), np.float32)
    img[:, 60:] = [0.8, 0.4, 0.2]
    m = np.zeros((100, 120), bool)
    m[10:90, 70:110] = True
    s = frame_stats(img, m)
    assert s["pixels"] == int(m.sum()) and s["brightness"] == pytest.approx(0.299 * 0.8 + 0.587 * 0.4 + 0.114 * 0.2)
    assert s["wb_r"] == pytest.approx(2.0) and s["contrast"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(InputError, match=r"mask: expected shape \(100, 120\)"):
        frame_stats(img, m[:50])
    with pytest.raises(InputError, match="mask: 4 pixels, need at least 64"):
        frame_stats(img, np.pad(np.ones((2, 2), bool), ((0, 98), (0, 118))))
    with pytest.raises(InputError, match="rgb: expected uint8"):
        frame_stats(img.astype(np.int32))
    out = summarise([s, frame_stats(img)])
    assert out["frames"] == 2 and out["brightness"][0] <= out["brightness"][1] <= out["brightness"][2]
    with pytest.raises(InputError, match="no frames"):
        summarise([])


def test_colour_weight_scales_the_colour_the_network_reads_and_round_trips(tmp_path):
    torch.manual_seed(0)
    plain = make_descriptor("cae", 16)
    weighted = make_descriptor("cae", 16, patch=patch_params(colour_weight=0.25))
    weighted.load_state_dict(plain.state_dict())
    x = np.random.default_rng(2).uniform(-1, 1, (5, 4, 32, 32)).astype(np.float32)
    scaled = x.copy()
    scaled[:, :3] *= 0.25
    np.testing.assert_array_equal(weighted.encode(x), plain.encode(scaled))
    # reconstructions come back in the patches' units
    np.testing.assert_allclose(weighted.reconstruct(x)[:, :3] * 0.25, plain.reconstruct(scaled)[:, :3], atol=1e-6)
    assert "colour_weight" not in patch_params() and plain.colour_weight == 1.0  # old files keep their parameters
    p = save_descriptor(weighted, tmp_path / "w.safetensors")
    back = load_descriptor(p)
    assert back.colour_weight == 0.25 and back.patch["colour_weight"] == 0.25
    np.testing.assert_array_equal(back.encode(x), weighted.encode(x))
    for bad in (0.0, 1.5, "half"):
        with pytest.raises(DescriptorError, match="colour_weight must be a number in \\(0, 1\\]"):
            make_descriptor("cae", 16, patch=dict(patch_params(), colour_weight=bad))


def test_colour_jitter_changes_colour_only_and_draws_nothing_when_off():
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.5, 0.5, (64, 4, 32, 32)).astype(np.float32)
    state = np.random.default_rng(4)
    before = state.bit_generator.state
    np.testing.assert_array_equal(augment.colour_jitter(x, state, augment.JITTER_OFF), x)
    assert state.bit_generator.state == before
    y = augment.colour_jitter(x, state, {"gain": 1.6, "white_balance": 0.1, "saturation": 1.4})
    np.testing.assert_array_equal(y[:, 3], x[:, 3])
    assert np.abs(y[:, :3]).max() <= 1.0 and not np.allclose(y[:, :3], x[:, :3])
    # a gain alone multiplies colour c = (x + 1) / 2 by one factor per patch, within [1/1.6, 1.6]
    dark = rng.uniform(-0.8, -0.3, x.shape).astype(np.float32)   # no value clips at a gain of 1.6
    g = augment.colour_jitter(dark, np.random.default_rng(5), {"gain": 1.6})
    ratio = ((g[:, :3] + 1) / (dark[:, :3] + 1)).reshape(64, -1)
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[:, :1], ratio.shape), rtol=1e-5)
    assert ratio.min() >= 1 / 1.6 - 1e-6 and ratio.max() <= 1.6 + 1e-6
    with pytest.raises(InputError, match="colour_jitter needs gain >= 1"):
        train.full_conf({"colour_jitter": {"gain": 0.5}})
    with pytest.raises(InputError, match="colour_weight must be a number in"):
        train.full_conf({"colour_weight": 0})


def test_a_record_without_the_colour_keys_matches_a_run_that_leaves_them_off():
    c = train.full_conf({})
    old = {k: v for k, v in c.items() if k not in ("colour_weight", "colour_jitter")}
    assert train._differences({"conf": old, "inputs": []}, {"conf": c, "inputs": []}) == []
    new = train.full_conf({"colour_weight": 0.5})
    assert "colour_weight" in train._differences({"conf": old, "inputs": []}, {"conf": new, "inputs": []})[0]


def test_zero_steps_reissue_the_starting_weights_with_a_new_colour_weight(tmp_path):
    torch.manual_seed(1)
    src = make_descriptor("cae", 16)
    init = save_descriptor(src, tmp_path / "init.safetensors")
    pool = np.random.default_rng(6).uniform(-1, 1, (300, 4, 32, 32)).astype(np.float32)
    np.save(tmp_path / "pool.npy", pool)
    conf = {"architecture": "cae", "feature_dim": 16, "iterations": 0, "warmup": 0, "colour_weight": 0.25, "threads": 1,
            "init_weights": str(init)}
    out = load_descriptor(train.main(conf, [tmp_path / "pool.npy"], tmp_path / "out"))
    assert out.colour_weight == 0.25
    for k, v in src.state_dict().items():
        assert torch.equal(out.state_dict()[k], v)
    np.testing.assert_array_equal(out.feature_mean, train.feature_mean(out, [pool]))   # of the weighted patches
    assert not np.allclose(out.feature_mean, train.feature_mean(src, [pool]), atol=1e-4)
    with pytest.raises(InputError, match="iterations must be >= 1 \\(0 only with init_weights"):
        train.full_conf({"iterations": 0, "warmup": 0})
