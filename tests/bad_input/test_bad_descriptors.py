"""Bad descriptor inputs: weights holding NaN or infinity are refused at load (naming the file
and the tensor); patches with NaN or outside [-1, 1] are refused by encode and reconstruct
(InputError saying how many and the range found), within a small tolerance."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from codebook.descriptors import RANGE_TOLERANCE, load_descriptor, make_descriptor, save_descriptor
from gen.errors import DescriptorError, InputError


def _patches(n=4, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 4, 32, 32)).astype(np.float32)


@pytest.fixture(scope="module")
def cae():
    torch.manual_seed(0)
    return make_descriptor("cae", 32)


@pytest.mark.parametrize("arch, value", [("cae", float("nan")), ("cae", float("inf")), ("ae", float("nan")),
                                         ("ae", float("-inf"))])
def test_weights_with_non_finite_values_are_refused(arch, value, tmp_path):
    torch.manual_seed(0)
    m = make_descriptor(arch, 32, **({"hidden": 64} if arch == "ae" else {}))
    name, param = list(m.named_parameters())[-1]
    with torch.no_grad():
        param.view(-1)[0] = value
    path = save_descriptor(m, tmp_path / "w.safetensors")
    with pytest.raises(DescriptorError) as e:
        load_descriptor(path)
    assert str(path) in str(e.value) and repr(name) in str(e.value) and "NaN or infinite" in str(e.value)


def test_finite_weights_load(cae, tmp_path):
    path = save_descriptor(cae, tmp_path / "w.safetensors")
    x = _patches()
    assert np.array_equal(load_descriptor(path).encode(x), cae.encode(x))


def _set(value, count=1):
    x = _patches()
    x.reshape(-1)[:count] = value
    return x


BAD_PATCHES = {
    "nan": (_set(np.nan), "1 of 4 patches are not finite values in [-1, 1] (1 values NaN"),
    "inf": (_set(np.inf, 3), "1 of 4 patches are not finite values in [-1, 1] (3 values NaN"),
    "above_one": (_set(1.5), "1 outside [-1, 1]; finite range found [-0.9998, 1.5]"),
    "below_minus_one": (_set(-3.0), "finite range found [-3, "),
    "depth_in_mm": (_patches() * 800, "4 of 4 patches"),
}


@pytest.mark.parametrize("case", sorted(BAD_PATCHES))
@pytest.mark.parametrize("method", ["encode", "reconstruct"])
def test_bad_patches_are_refused(case, method, cae):
    x, words = BAD_PATCHES[case]
    with pytest.raises(InputError) as e:
        getattr(cae, method)(x)
    assert words in str(e.value) and "[-1, 1]" in str(e.value)


def test_patches_within_the_tolerance_are_encoded(cae):
    x = np.clip(_patches() * (1 + RANGE_TOLERANCE / 2), -1 - RANGE_TOLERANCE / 2, 1 + RANGE_TOLERANCE / 2)
    assert np.isfinite(cae.encode(x)).all()


def test_pca_fit_refuses_nan():
    with pytest.raises(InputError, match="NaN"):
        make_descriptor("pca", 8).fit(np.concatenate([_patches(20), _set(np.nan)]))
