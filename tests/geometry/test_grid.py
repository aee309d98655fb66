"""The working grid and the maps carried back to the full grid, against numpy."""
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from broccoli_jax.geometry.grid import decimate, to_full_grid


@given(st.integers(3, 17), st.integers(3, 17), st.integers(1, 4), st.integers(0, 2**31 - 1))
def test_full_grid_pixels_take_the_pixel_they_were_decimated_to(h, w, f, seed):
    x = np.random.default_rng(seed).integers(0, 9, (h, w)).astype(np.int32)
    small = np.asarray(decimate(x, f))
    assert small.shape == (-(-h // f), -(-w // f))
    np.testing.assert_array_equal(small, x[::f, ::f])
    full = np.asarray(to_full_grid(small, (h, w), f))
    rows, cols = np.meshgrid(np.arange(h) // f, np.arange(w) // f, indexing="ij")
    np.testing.assert_array_equal(full, small[rows, cols])
