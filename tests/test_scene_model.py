import numpy as np
import pytest

from sago_core.errors import ShapeError
from sago_core.scene.model import SH_C0, GaussianScene


def make(n=5, k=1):
    rng = np.random.default_rng(0)
    return GaussianScene(
        means=rng.normal(size=(n, 3)),
        quats=np.tile([1.0, 0, 0, 0], (n, 1)),
        log_scales=np.full((n, 3), -3.0),
        opacity_logits=np.zeros(n),
        sh=rng.normal(size=(n, k, 3)),
        extras={"nx": np.arange(n, dtype=np.float32)},
    )


def test_subset_keeps_file_order_indices_and_extras():
    s = make(6)
    sub = s.subset(np.array([4, 1]))
    assert sub.n == 2
    np.testing.assert_array_equal(sub.indices, [4, 1])
    np.testing.assert_array_equal(sub.extras["nx"], [4, 1])
    subsub = sub.subset(np.array([True, False]))
    np.testing.assert_array_equal(subsub.indices, [4])
    np.testing.assert_array_equal(subsub.means, s.means[[4]])


def test_derived_properties():
    s = make(3, k=4)
    assert s.sh_degree == 1
    np.testing.assert_allclose(s.opacities, 0.5)
    np.testing.assert_allclose(s.scales, np.exp(-3.0), rtol=1e-6)
    np.testing.assert_allclose(s.base_colors, np.clip(0.5 + SH_C0 * s.sh[:, 0], 0, 1), rtol=1e-6)


def test_wrong_shapes_are_named():
    with pytest.raises(ShapeError, match="quats"):
        GaussianScene(np.zeros((2, 3)), np.zeros((3, 4)), np.zeros((2, 3)), np.zeros(2), np.zeros((2, 1, 3)))
    with pytest.raises(ValueError, match="K must be"):
        GaussianScene(np.zeros((2, 3)), np.zeros((2, 4)), np.zeros((2, 3)), np.zeros(2), np.zeros((2, 2, 3)))


def test_concatenate_pads_sh():
    a, b = make(2, k=1), make(3, k=16)
    c = GaussianScene.concatenate([a, b])
    assert c.n == 5 and c.sh.shape == (5, 16, 3)
    np.testing.assert_array_equal(c.sh[:2, 1:], 0)
    np.testing.assert_array_equal(c.indices, np.arange(5))
