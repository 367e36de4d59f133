"""Descriptor models (codebook/cae.py, ae.py, pca.py) and their safetensors weights files."""
import json
import os

import numpy as np
import pytest
import torch
from torch import nn

from codebook.descriptors import (FORMAT, FORMAT_VERSION, load_descriptor, make_descriptor,
                                  read_descriptor_metadata, save_descriptor)


@pytest.fixture
def one_thread():
    """Bit-identity holds for a fixed thread count; pin it so the BLAS cannot vary it."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def random_patches(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 4, 32, 32)).astype(np.float32)


def small(arch, f):
    torch.manual_seed(0)
    kw = {"hidden": 128} if arch == "ae" else {}
    m = make_descriptor(arch, f, **kw)
    if arch == "pca":
        m.fit(random_patches(300, seed=1))
    return m


@pytest.mark.parametrize("arch", ["cae", "ae", "pca"])
@pytest.mark.parametrize("f", [32, 64, 128, 256])
def test_encode_gives_n_by_f_float32(arch, f):
    m = small(arch, f)
    x = random_patches(37)
    z = m.encode(x, batch_size=16)
    assert z.shape == (37, f) and z.dtype == np.float32 and np.isfinite(z).all()
    assert np.array_equal(m.encode(torch.from_numpy(x), batch_size=16), z)  # torch input too
    r = m.reconstruct(x[:5])
    assert r.shape == (5, 4, 32, 32) and r.dtype == np.float32
    d = m.decode(z[:5])
    assert d.shape == (5, 4, 32, 32) and d.dtype == np.float32


def test_cae_is_the_papers_architecture_and_fits_the_budget():
    m = make_descriptor("cae", 128)
    convs = [c for c in m.encoder if isinstance(c, nn.Conv2d)]
    assert len(convs) >= 2 and all(c.kernel_size == (5, 5) for c in convs)
    assert any(isinstance(c, nn.PReLU) for c in m.encoder)
    kinds = [type(c) for c in m.encoder]
    assert kinds.count(nn.MaxPool2d) == 1 and kinds.index(nn.MaxPool2d) == 2  # after the first conv
    assert isinstance(m.bottleneck, nn.Linear) and m.bottleneck.out_features == 128
    ups = [c for c in m.decoder if isinstance(c, nn.ConvTranspose2d)]
    assert len(ups) == 1 and ups[0].kernel_size == (2, 2) and ups[0].stride == (2, 2)
    assert m.encoder_macs() < 2.0e6  # sized for >= 20k patches/s on 2 CPU cores (1.56 M MAC)
    m.channels_last = False
    x = torch.from_numpy(random_patches(8))
    with torch.no_grad():
        a = m.features(x)
        m.channels_last = True
        b = m.features(x)
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_cae_initialisation_keeps_the_signal_scale():
    """He initialisation: the signal neither vanishes nor explodes through the nine layers (with
    PyTorch's default init the output's std is ~100x smaller than the input's and training stalls)."""
    x = torch.from_numpy(random_patches(256, seed=4))
    for seed in (0, 1):
        torch.manual_seed(seed)
        m = make_descriptor("cae", 128)
        with torch.no_grad():
            z, y = m.features(x), m(x)
        for name, v in (("features", z), ("reconstruction", y)):
            ratio = float(v.std() / x.std())
            assert 0.2 < ratio < 5, (name, ratio)


def test_ae_uses_tanh_layers():
    m = make_descriptor("ae", 64, hidden=256)
    assert [type(l) for l in m.encoder] == [nn.Linear, nn.Tanh, nn.Linear, nn.Tanh]
    assert m.encoder[0].in_features == 4096 and m.encoder[2].out_features == 64
    z = m.encode(random_patches(4))
    assert np.all(np.abs(z) <= 1)


def test_cae_tanh_features_round_trip_and_bad_activation_is_refused(tmp_path, one_thread):
    torch.manual_seed(0)
    m = make_descriptor("cae", 32, feature_activation="tanh")
    x = random_patches(20)
    z = m.encode(x)
    assert np.all(np.abs(z) < 1) and z.std() > 0.05
    back = load_descriptor(save_descriptor(m, tmp_path / "t.safetensors"))
    assert back.feature_activation == "tanh" and np.array_equal(back.encode(x), z)
    with pytest.raises(ValueError, match="feature_activation"):
        make_descriptor("cae", 32, feature_activation="relu")


@pytest.mark.parametrize("arch", ["cae", "pca"])
def test_feature_mean_round_trips_and_unit_features_have_length_one(arch, tmp_path, one_thread):
    m = small(arch, 32)
    x = random_patches(30)
    z = m.encode(x)
    u0 = m.encode(x, unit=True)          # no stored mean: plain unit length
    assert np.allclose(np.linalg.norm(u0, axis=1), 1, atol=1e-5)
    assert np.allclose(u0, z / np.linalg.norm(z, axis=1, keepdims=True), atol=1e-6)
    m.feature_mean = z.mean(0)
    back = load_descriptor(save_descriptor(m, tmp_path / "m.safetensors"))
    assert np.array_equal(back.feature_mean, m.feature_mean)
    u = back.encode(x, unit=True)
    assert np.array_equal(u, m.normalise(z)) and np.allclose(np.linalg.norm(u, axis=1), 1, atol=1e-5)
    assert np.allclose(u, (z - z.mean(0)) / np.linalg.norm(z - z.mean(0), axis=1, keepdims=True), atol=1e-5)
    with pytest.raises(ValueError, match="features"):
        m.normalise(z[:, :5])
    # a feature_mean of the wrong length in the metadata is refused, naming the key
    from safetensors import safe_open
    from safetensors.torch import save_file
    with safe_open(str(tmp_path / "m.safetensors"), framework="pt") as f:
        meta, t = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    save_file(t, str(tmp_path / "bad.safetensors"), metadata=dict(meta, feature_mean="[1.0, 2.0]"))
    with pytest.raises(ValueError, match="feature_mean must hold 32"):
        load_descriptor(tmp_path / "bad.safetensors")


def test_pca_recovers_a_low_dimensional_set():
    rng = np.random.default_rng(3)
    basis = rng.normal(size=(20, 4096))
    x = (rng.normal(size=(500, 20)) @ basis * 0.01).reshape(-1, 4, 32, 32).astype(np.float32)
    m = make_descriptor("pca", 32).fit(x, batch_size=128)
    np.testing.assert_allclose(m.reconstruct(x), x, atol=1e-4)
    ev = m.explained_variance.numpy()
    assert np.all(np.diff(ev) <= 1e-6) and ev[20:].max() < 1e-6 * ev[0]
    m2 = make_descriptor("pca", 32).fit(x, batch_size=77)   # deterministic, batch-independent
    np.testing.assert_allclose(m2.encode(x), m.encode(x), atol=1e-4)
    with pytest.raises(ValueError, match="patches"):
        m.fit(x[:32])


def test_pca_covariance_path_matches_the_gram_path():
    rng = np.random.default_rng(4)
    x = (rng.normal(size=(400, 8)) * np.arange(8, 0, -1) @ rng.normal(size=(8, 4096)) * 0.01
         + rng.normal(size=(400, 4096)) * 1e-3).reshape(-1, 4, 32, 32).astype(np.float32)
    cov = make_descriptor("pca", 32).fit(x, batch_size=150, method="covariance")
    gram = make_descriptor("pca", 32).fit(x, method="gram")
    np.testing.assert_allclose(cov.components[:8].numpy() @ gram.components[:8].numpy().T,
                               np.eye(8), atol=1e-3)
    np.testing.assert_allclose(cov.explained_variance[:8], gram.explained_variance[:8], rtol=1e-4)


@pytest.mark.parametrize("arch", ["cae", "ae", "pca"])
def test_weights_round_trip_bit_identical(arch, tmp_path, one_thread):
    m = small(arch, 64)
    x = random_patches(50)
    z = m.encode(x)
    path = save_descriptor(m, tmp_path / f"{arch}.safetensors", training={"data": "random", "seed": 0})
    back = load_descriptor(path, architecture=arch, feature_dim=64, metric_size_mm=50.0)
    assert type(back) is type(m)
    for k, v in m.state_dict().items():
        assert torch.equal(v, back.state_dict()[k]), k
    assert np.array_equal(back.encode(x), z)
    meta = read_descriptor_metadata(path)
    assert meta["format"] == FORMAT and meta["format_version"] == FORMAT_VERSION
    assert meta["architecture"] == arch and meta["feature_dim"] == 64
    assert meta["patch"]["size"] == 32 and meta["patch"]["metric_size_mm"] == 50.0
    assert json.loads(meta["training"]) == {"data": "random", "seed": 0}
    if arch == "cae":
        assert meta["config"]["widths"] == list(m.widths)
    assert not list(tmp_path.glob("*.tmp"))


def test_loading_another_architecture_or_f_raises(tmp_path):
    path = save_descriptor(small("cae", 128), tmp_path / "cae128.safetensors")
    with pytest.raises(ValueError, match="architecture 'cae', expected 'ae'"):
        load_descriptor(path, architecture="ae")
    with pytest.raises(ValueError, match="F=128, expected F=64"):
        load_descriptor(path, feature_dim=64)
    with pytest.raises(ValueError, match="50.0 mm patches, expected 40"):
        load_descriptor(path, metric_size_mm=40)
    with pytest.raises(ValueError, match="expected 64x64"):
        load_descriptor(path, patch_size=64)


def test_truncated_and_foreign_files_raise_clear_errors(tmp_path):
    from safetensors.torch import save_file
    good = save_descriptor(small("cae", 32), tmp_path / "good.safetensors").read_bytes()
    for cut in (0, 6, 40, len(good) // 2, len(good) - 1):
        p = tmp_path / f"cut{cut}.safetensors"
        p.write_bytes(good[:cut])
        with pytest.raises(ValueError, match="truncated|not a safetensors"):
            load_descriptor(p)
    # A safetensors file from elsewhere: no patchvote metadata.
    p = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(3)}, str(p))
    with pytest.raises(ValueError, match="not a patchvote descriptor"):
        load_descriptor(p)
    # Right metadata, wrong tensors.
    meta = {k: (json.dumps(v) if isinstance(v, dict) else str(v))
            for k, v in read_descriptor_metadata(tmp_path / "good.safetensors").items()}
    save_file({"w": torch.zeros(3)}, str(p), metadata=meta)
    with pytest.raises(ValueError, match="missing"):
        load_descriptor(p)
    # Metadata claiming other widths than the tensors have.
    cfg = json.loads(meta["config"])
    meta["config"] = json.dumps(dict(cfg, widths=[8, 16, 16]))
    m = small("cae", 32)
    save_file({k: v.contiguous() for k, v in m.state_dict().items()}, str(p), metadata=meta)
    with pytest.raises(ValueError, match="expects"):
        load_descriptor(p)
    # A torch pickle is refused, not unpickled.
    p = tmp_path / "model.pt"
    torch.save(m.state_dict(), p)
    with pytest.raises(ValueError, match="pickle"):
        load_descriptor(p)
    with pytest.raises(FileNotFoundError):
        load_descriptor(tmp_path / "absent.safetensors")


def test_bad_inputs_name_the_argument():
    m = small("cae", 32)
    with pytest.raises(ValueError, match="patches"):
        m.encode(np.zeros((3, 3, 32, 32), np.float32))
    with pytest.raises(ValueError, match="features"):
        m.decode(np.zeros((3, 16), np.float32))
    with pytest.raises(ValueError, match="unknown architecture"):
        make_descriptor("vgg", 128)
    with pytest.raises(ValueError, match="widths"):
        make_descriptor("cae", 128, widths=(8, 16))


# --- training stage ---------------------------------------------------------------------

def _write_inputs(tmp_path, n=(300, 200)):
    paths = []
    for i, k in enumerate(n):
        rng = np.random.default_rng(10 + i)
        # Smooth-ish patches so the loss can fall: low-frequency cosines per channel.
        yy, xx = np.mgrid[0:32, 0:32] / 32.0
        f = rng.uniform(0.5, 3, (k, 4, 1, 1))
        ph = rng.uniform(0, 6.3, (k, 4, 1, 1))
        x = (0.8 * np.cos(f * (xx + yy) * np.pi + ph)).astype(np.float32)
        p = tmp_path / f"patches{i}.npy"
        np.save(p, x)
        paths.append(p)
    return paths


def test_draw_batch_augments_by_flips_and_colour_permutations():
    from codebook.augment import draw_batch
    a = random_patches(50)
    x = draw_batch([a[:20], a[20:]], np.random.default_rng(0), 64, augment=True)
    assert x.shape == (64, 4, 32, 32) and x.dtype == np.float32
    # every drawn patch is a flipped / colour-permuted copy of an input patch; depth is never permuted
    for p in x[:10]:
        hits = [j for j in range(50) for q in (a[j], a[j][:, :, ::-1], a[j][:, ::-1, :], a[j][:, ::-1, ::-1])
                if np.array_equal(np.sort(q[:3].reshape(3, -1), 0), np.sort(p[:3].reshape(3, -1), 0))
                and np.array_equal(q[3], p[3])]
        assert hits


def test_training_resumes_bit_identically_and_refuses_other_conf(tmp_path, one_thread):
    import io
    from codebook.train import main
    inputs = _write_inputs(tmp_path)
    conf = {"architecture": "cae", "feature_dim": 32, "iterations": 6, "batch_size": 16,
            "lr": 1e-3, "checkpoint_every": 2, "log_every": 2, "seed": 3, "warmup": 2}
    log = io.StringIO()
    w_full = main(conf, inputs, tmp_path / "full", log=log)
    assert "loss" in log.getvalue() and w_full.name == "descriptor.safetensors"
    main(conf, inputs, tmp_path / "split", max_steps=3, log=io.StringIO())
    assert not (tmp_path / "split" / "descriptor.safetensors").exists()
    log = io.StringIO()
    w_split = main(conf, inputs, tmp_path / "split", log=log)
    assert "resuming" in log.getvalue()
    a, b = load_descriptor(w_full, architecture="cae", feature_dim=32), load_descriptor(w_split)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    assert np.array_equal(a.feature_mean, b.feature_mean)
    assert json.loads(read_descriptor_metadata(w_full)["training"])["steps"] == 6
    assert main(conf, inputs, tmp_path / "full", log=io.StringIO()) == w_full   # complete: no-op
    with pytest.raises(FileExistsError, match=r"conf keys \['lr'\].*overwrite"):
        main(dict(conf, lr=1e-2), inputs, tmp_path / "full", log=io.StringIO())
    # a complete run whose weights predate the stored feature mean gets it added, nothing else changes
    b.feature_mean = None
    save_descriptor(b, w_split, training=read_descriptor_metadata(w_split)["training"])
    log = io.StringIO()
    assert main(conf, inputs, tmp_path / "split", log=log) == w_split
    assert "adding its feature mean" in log.getvalue()
    c = load_descriptor(w_split)
    assert np.array_equal(c.feature_mean, a.feature_mean)
    assert all(torch.equal(v, c.state_dict()[k]) for k, v in a.state_dict().items())
    main(dict(conf, iterations=2, warmup=1), inputs, tmp_path / "full", overwrite=True, log=io.StringIO())
    with pytest.raises(ValueError, match="unknown train setting .learning_rate."):
        main(dict(conf, learning_rate=1), inputs, tmp_path / "x")


def test_reconstruction_sheet_lays_out_colour_and_depth():
    from codebook.picture import reconstruction_sheet
    x = np.zeros((2, 4, 32, 32), np.float32)
    x[:, 0] = 1.0          # red
    x[:, 3] = -1.0         # nearest depth: white
    img = reconstruction_sheet(x, [np.full_like(x, -1.0)], scale=1)
    assert img.shape == (64, 128, 3)
    assert (img[:32, :32] == [255, 127, 127]).all() and (img[:32, 32:64] == 255).all()
    assert (img[32:, :32] == 0).all() and (img[32:, 32:64] == 255).all()   # -1 depth: near, white
    with pytest.raises(ValueError, match=r"rows\[0\].*\(2, 4, 32, 32\)"):
        reconstruction_sheet(x, [x[:1]])


def test_learning_rate_warms_up_then_decays():
    from codebook.train import full_conf, learning_rate
    c = full_conf({"lr": 1e-3, "iterations": 1000, "warmup": 100})
    lrs = np.array([learning_rate(c, s) for s in range(1000)])
    assert lrs[0] == pytest.approx(1e-5) and lrs[99] == pytest.approx(1e-3)
    assert np.all(np.diff(lrs[:100]) > 0) and np.all(np.diff(lrs[100:]) <= 0)
    assert lrs[550] == pytest.approx(0.5e-3, rel=1e-2) and lrs[-1] < 1e-6
    c = full_conf({"lr": 1e-3, "iterations": 1000, "warmup": 0, "lr_schedule": "constant"})
    assert {learning_rate(c, s) for s in (0, 500, 999)} == {1e-3}
    with pytest.raises(ValueError, match="lr_schedule"):
        full_conf({"lr_schedule": "step"})
    with pytest.raises(ValueError, match="warmup"):
        full_conf({"warmup": -1})
    with pytest.raises(ValueError, match="below iterations"):
        full_conf({"warmup": 200, "iterations": 100})
    with pytest.raises(ValueError, match="feature_activation"):
        full_conf({"architecture": "ae", "feature_activation": "tanh"})
    with pytest.raises(ValueError, match="feature_activation"):
        full_conf({"feature_activation": "relu"})


def test_training_lowers_the_loss_and_fits_pca(tmp_path):
    import io
    import re
    from codebook.train import main
    inputs = _write_inputs(tmp_path)
    log = io.StringIO()
    main({"architecture": "ae", "hidden": 64, "feature_dim": 32, "iterations": 40, "batch_size": 32,
          "lr": 3e-3, "warmup": 5, "lr_schedule": "constant", "log_every": 10, "checkpoint_every": 40}, inputs, tmp_path / "ae", log=log)
    losses = [float(v) for v in re.findall(r"loss ([0-9.]+)", log.getvalue())]
    assert len(losses) == 4 and losses[-1] < 0.7 * losses[0]
    ae = load_descriptor(tmp_path / "ae" / "descriptor.safetensors")
    assert ae.feature_mean.shape == (32,) and np.isfinite(ae.feature_mean).all()
    from gen.formats.png import read_png
    sheet = read_png(tmp_path / "ae" / "reconstruction.png")   # inputs over reconstructions
    assert sheet.shape == (2 * 32 * 3, 8 * 64 * 3, 3) and sheet.dtype == np.uint8
    w = main({"architecture": "pca", "feature_dim": 32, "pca_patches": 400}, inputs, tmp_path / "pca",
             log=io.StringIO())
    m = load_descriptor(w, architecture="pca")
    assert float(m.explained_variance[0]) > 0
    np.save(tmp_path / "bad.npy", np.zeros((3, 4, 32, 32)))
    with pytest.raises(ValueError, match="float32"):
        main({"architecture": "pca"}, [tmp_path / "bad.npy"], tmp_path / "bad")


def test_fine_tuning_starts_from_the_given_weights_and_refuses_another_model(tmp_path, one_thread):
    import io
    import re
    from codebook.train import main

    def run(conf, out):
        log = io.StringIO()
        w = main(conf, inputs, tmp_path / out, log=log)
        return w, float(re.findall(r"loss ([0-9.]+)", log.getvalue())[-1])

    inputs = _write_inputs(tmp_path)
    conf = {"architecture": "ae", "hidden": 64, "feature_dim": 32, "iterations": 60, "batch_size": 32,
            "lr": 3e-3, "warmup": 5, "lr_schedule": "constant", "log_every": 10, "checkpoint_every": 60,
            "seed": 1}
    first, _ = run(conf, "first")
    # one step at a negligible rate: from the given weights it stays on them, from scratch it does not
    tune = dict(conf, iterations=1, warmup=0, lr=1e-9, seed=2, init_weights=str(first))
    tuned, tuned_loss = run(tune, "tuned")
    fresh, fresh_loss = run(dict(tune, init_weights=None), "fresh")
    a, b, c = (load_descriptor(w).state_dict() for w in (first, tuned, fresh))
    assert max(float((v - b[k]).abs().max()) for k, v in a.items()) < 1e-6
    assert max(float((v - c[k]).abs().max()) for k, v in a.items()) > 1e-3
    assert tuned_loss < 0.8 * fresh_loss
    # the training record names the starting weights and their hash
    training = json.loads(read_descriptor_metadata(tuned)["training"])
    assert len(training["init"]["sha256"]) == 64 and training["conf"]["init_weights"] == str(first)
    assert training["init"]["training"]["conf"]["iterations"] == 60   # how the start was made
    # complete: a no-op, also when the same starting file is named another way
    for name in (str(first), os.path.relpath(first)):
        log = io.StringIO()
        assert main(dict(tune, init_weights=name), inputs, tmp_path / "tuned", log=log) == tuned
        assert "is complete" in log.getvalue()
    # weights inside the output folder would be cleared by --overwrite before being read: refused
    with pytest.raises(ValueError, match="init_weights.*output folder"):
        main(dict(tune, init_weights=str(tuned)), inputs, tmp_path / "tuned", overwrite=True)
    assert tuned.exists()
    # the starting file changed: another run, refused without overwrite, naming the cause
    save_descriptor(load_descriptor(fresh), first, training="")
    with pytest.raises(FileExistsError, match=r"other init_weights \(sha256 .*overwrite"):
        main(tune, inputs, tmp_path / "tuned", log=io.StringIO())
    with pytest.raises(ValueError, match=r"init_weights.*same model"):
        main(dict(tune, hidden=32), inputs, tmp_path / "other", log=io.StringIO())
    assert not (tmp_path / "other").exists()
    with pytest.raises(FileNotFoundError, match="init_weights"):
        main(dict(tune, init_weights=str(tmp_path / "missing.safetensors")), inputs, tmp_path / "m")
    with pytest.raises(ValueError, match="init_weights.*PCA"):
        main({"architecture": "pca", "init_weights": str(first)}, inputs, tmp_path / "p")


def test_a_record_from_before_init_weights_still_matches_but_not_one_before_lr_schedule(tmp_path, one_thread):
    import io
    from codebook.train import RECORD, main
    inputs = _write_inputs(tmp_path)
    conf = {"architecture": "ae", "hidden": 16, "feature_dim": 8, "iterations": 2, "batch_size": 8,
            "warmup": 1, "log_every": 1, "checkpoint_every": 1}
    w = main(conf, inputs, tmp_path / "run", log=io.StringIO())
    rec = json.loads((tmp_path / "run" / RECORD).read_text())
    del rec["conf"]["init_weights"]                     # as records of older versions are
    (tmp_path / "run" / RECORD).write_text(json.dumps(rec))
    log = io.StringIO()
    assert main(conf, inputs, tmp_path / "run", log=log) == w and "is complete" in log.getvalue()
    # a CAE record that spelled the linear bottleneck None (before it was "none") is the same run
    cae = dict(conf, architecture="cae", hidden=None, feature_dim=8, batch_size=4)
    w = main(cae, inputs, tmp_path / "cae", log=io.StringIO())
    rec_c = json.loads((tmp_path / "cae" / RECORD).read_text())
    assert rec_c["conf"]["feature_activation"] == "none"
    rec_c["conf"]["feature_activation"] = None
    (tmp_path / "cae" / RECORD).write_text(json.dumps(rec_c))
    log = io.StringIO()
    assert main(cae, inputs, tmp_path / "cae", log=log) == w and "is complete" in log.getvalue()
    # a key whose arrival changed what training does (runs before it had a constant rate) must not
    # be filled in: such a record is another run
    del rec["conf"]["lr_schedule"]
    (tmp_path / "run" / RECORD).write_text(json.dumps(rec))
    with pytest.raises(FileExistsError, match=r"conf keys \['lr_schedule'\]"):
        main(conf, inputs, tmp_path / "run", log=io.StringIO())


def test_codebook_cli_maps_flags_onto_the_stages_and_reports_bad_input(tmp_path, capsys, one_thread):
    from codebook.cli import main, parse_sets
    assert parse_sets(["lr=0.001", "widths=[8,16,32]", 'device="cuda"', "init_weights=a/b.safetensors"]) == {
        "lr": 0.001, "widths": [8, 16, 32], "device": "cuda", "init_weights": "a/b.safetensors"}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_sets(["lr"])
    inputs = _write_inputs(tmp_path)
    rc = main(["train", "--inputs", *map(str, inputs), "--out", str(tmp_path / "pca"),
               "--set", 'architecture="pca"', "feature_dim=8", "pca_patches=100"])
    assert rc == 0 and load_descriptor(tmp_path / "pca" / "descriptor.safetensors").feature_dim == 8
    np.save(tmp_path / "bad.npy", np.zeros((3, 4, 32, 32)))
    assert main(["train", "--inputs", str(tmp_path / "bad.npy"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "codebook train: error:" in err and "bad.npy" in err and "float32" in err
    assert main(["nosuch"]) == 2 and "unknown stage 'nosuch'" in capsys.readouterr().err
