"""The segmentation CNN's building blocks: SegNet pooling indices, shapes, parameters."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from broccoli_jax.cnn.infer import logits
from broccoli_jax.cnn.model import (
    CNNConfig,
    SegNet,
    cnn_input,
    fold_batch_norm,
    max_pool_with_indices,
    max_unpool,
    pad_to_multiple,
)

# Distinct values: ties would make "where the maximum was" ambiguous (and XLA flushes
# subnormals to zero).
_distinct = st.integers(1, 3).flatmap(lambda h: st.integers(1, 3).flatmap(
    lambda w: arrays(np.float32, (1, 2 * h, 2 * w, 2), unique=True,
                     elements=st.floats(-1e3, 1e3, width=32, allow_subnormal=False))))


@pytest.mark.slow
@given(_distinct)
def test_pool_and_unpool_against_numpy(x):
    pooled, idx = max_pool_with_indices(jnp.asarray(x))
    b, h, w, c = x.shape
    win = x.reshape(b, h // 2, 2, w // 2, 2, c)
    np.testing.assert_array_equal(np.asarray(pooled), win.max(axis=(2, 4)))
    # Unpooling puts each maximum back where it was and zeros elsewhere.
    keep = (x == np.repeat(np.repeat(win.max(axis=(2, 4)), 2, 1), 2, 2))
    np.testing.assert_array_equal(np.asarray(max_unpool(pooled, idx)), np.where(keep, x, 0.0))


def test_unpool_gradient_reaches_only_the_maxima():
    x = jnp.asarray(np.random.default_rng(0).normal(size=(1, 4, 6, 3)), jnp.float32)
    w = jnp.asarray(np.random.default_rng(1).normal(size=(1, 4, 6, 3)), jnp.float32)
    g = jax.grad(lambda x: jnp.sum(w * max_unpool(*max_pool_with_indices(x))))(x)
    pooled, idx = max_pool_with_indices(x)
    at_max = np.asarray(max_unpool(jnp.ones_like(pooled), idx)) > 0
    np.testing.assert_allclose(np.asarray(g), np.where(at_max, np.asarray(w), 0.0), rtol=1e-6)


def test_thesis_sized_encoder_is_vgg16():
    """Width 64: the encoder's convolutions are VGG16's 13 (14,714,688 parameters for 3
    input channels; 3 more input channels add 3 x 3 x 3 x 64 weights)."""
    params = jax.eval_shape(lambda: SegNet(CNNConfig(width=64)).init(
        jax.random.key(0), jnp.zeros((1, 32, 32, 6))))["params"]
    enc = {k: v for k, v in params.items() if k.startswith("enc")}
    assert len(enc) == 13
    assert sum(int(np.prod(a.shape)) for v in enc.values() for a in jax.tree.leaves(v)) \
        == 14_714_688 + 3 * 3 * 3 * 64
    widths = [enc[f"enc{b}_0"]["kernel"].shape[-1] for b in range(5)]
    assert widths == [64, 128, 256, 512, 512]
    n_conv = len(params)
    assert n_conv == 13 + 8 + 1  # encoder, decoder, the final 1 x 1 classifier
    assert params["classify"]["kernel"].shape == (1, 1, 64, 2)


@pytest.mark.slow
@pytest.mark.parametrize("shape", [(20, 24), (37, 50)])
def test_any_grid_size_is_padded_and_cropped_back(shape):
    cfg = CNNConfig(width=2, encoder_convs=(1, 1, 1))
    params = SegNet(cfg).init(jax.random.key(0), jnp.zeros((1, 16, 16, 6)))
    x = jnp.ones(shape + (6,))
    out = logits(params, x, cnn=cfg)
    assert out.shape == shape + (2,)
    # The padded zeros do not leak into a cropped-back border where data is constant:
    # same result as the explicitly padded input, cropped.
    manual = SegNet(cfg).apply(params, pad_to_multiple(x[None], 4))[0, :shape[0], :shape[1]]
    np.testing.assert_allclose(np.asarray(out), np.asarray(manual), rtol=1e-6)


def test_input_channels_zero_nan():
    xyz = jnp.array([[[jnp.nan, jnp.nan, jnp.nan], [0.1, 0.2, 0.7]]])
    nrm = jnp.array([[[jnp.nan, jnp.nan, jnp.nan], [0.0, 0.0, -1.0]]])
    x = np.asarray(cnn_input(xyz, nrm))
    assert x.shape == (1, 2, 6)
    np.testing.assert_array_equal(x[0, 0], 0.0)
    np.testing.assert_allclose(x[0, 1], [0.1, 0.2, 0.7, 0.0, 0.0, -1.0])


def test_config_round_trip_and_validation():
    cfg = CNNConfig(width=8, encoder_convs=(2, 2, 3), decoder_convs=1)
    assert CNNConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.levels == 2
    with pytest.raises(ValueError, match="width"):
        CNNConfig(width=0)


@pytest.mark.slow
def test_folded_batch_norm_equals_the_normalised_network():
    # Three levels with a bridge (encoder ends at 8 channels, the decoder starts at 4).
    cfg = CNNConfig(width=2, encoder_convs=(1, 2, 1), decoder_convs=2)
    bn = SegNet(cfg, batch_norm=True)
    x = jax.random.normal(jax.random.key(1), (2, 16, 20, 6))
    var = bn.init(jax.random.key(0), x)
    # Running statistics from a few training-mode passes, and scales and offsets far
    # from their initial 1 and 0, so every term of the fold matters.
    for i in range(3):
        _, upd = bn.apply(var, x * (1 + i), train=True, mutable=["batch_stats"])
        var = {"params": var["params"], "batch_stats": upd["batch_stats"]}
    leaves, tree = jax.tree.flatten(var["params"])
    keys = jax.random.split(jax.random.key(2), len(leaves))
    var = {"params": jax.tree.unflatten(tree, [a + 0.3 * jax.random.normal(k, a.shape)
                                               for a, k in zip(leaves, keys, strict=True)]),
           "batch_stats": var["batch_stats"]}
    want = bn.apply(var, x)
    folded = fold_batch_norm(var)
    plain = SegNet(cfg)
    shapes = jax.tree.map(lambda a: a.shape, plain.init(jax.random.key(0), x))
    assert jax.tree.map(lambda a: a.shape, folded) == shapes
    got = plain.apply(folded, x)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=2e-4, atol=2e-4)
    # Training mode normalises by the batch instead: a different function.
    train_out, _ = bn.apply(var, x, train=True, mutable=["batch_stats"])
    assert not np.allclose(np.asarray(train_out), np.asarray(want), atol=1e-3)
