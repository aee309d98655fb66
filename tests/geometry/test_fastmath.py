"""The polynomial atan2 / cos / sin against numpy in float64, computed_once, and the
short-axis helpers against the reductions they replace."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.geometry.fastmath import atan2, computed_once, cos_sin

# Subnormals excluded: XLA on CPU flushes them to zero.
FLOATS = st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=False, width=32)
ATAN2 = jax.jit(atan2)


def test_atan2_over_many_scales():
    rng = np.random.default_rng(0)
    n = 200_000
    y = (rng.normal(size=n) * 10.0 ** rng.uniform(-8, 8, n)).astype(np.float32)
    x = (rng.normal(size=n) * 10.0 ** rng.uniform(-8, 8, n)).astype(np.float32)
    got = np.asarray(jax.jit(atan2)(y, x), np.float64)
    np.testing.assert_allclose(got, np.arctan2(y.astype(np.float64), x.astype(np.float64)),
                               rtol=0, atol=3e-7)


@settings(max_examples=300, deadline=None)
@given(FLOATS, FLOATS)
def test_atan2_matches_numpy_including_zeros_and_signs(y, x):
    y, x = np.float32(y), np.float32(x)
    got = float(ATAN2(y, x))
    want = float(np.arctan2(np.float64(y), np.float64(x)))
    assert abs(got - want) <= 3e-7
    assert np.signbit(got) == np.signbit(np.arctan2(y, x))  # -0 and -pi where numpy has them


def test_atan2_signed_zeros_exactly_as_numpy():
    for y in (0.0, -0.0):
        for x in (0.0, -0.0, 1.0, -1.0):
            got = np.float32(atan2(np.float32(y), np.float32(x)))
            want = np.arctan2(np.float32(y), np.float32(x))
            assert got == want and np.signbit(got) == np.signbit(want), (y, x, got, want)


def test_cos_sin_on_half_turn():
    t = np.linspace(-np.pi / 2, np.pi / 2, 100_001).astype(np.float32)
    c, s = jax.jit(cos_sin)(t)
    t64 = t.astype(np.float64)
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(t64), rtol=0, atol=2e-7)
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(t64), rtol=0, atol=2e-7)


def test_atan2_gradient_matches_the_exact_one():
    rng = np.random.default_rng(1)
    y, x = rng.normal(size=(2, 64)).astype(np.float32)
    gy, gx = jax.vmap(jax.grad(atan2, argnums=(0, 1)))(y, x)
    r2 = x.astype(np.float64) ** 2 + y.astype(np.float64) ** 2
    np.testing.assert_allclose(gy, x / r2, rtol=2e-5, atol=1e-6)
    np.testing.assert_allclose(gx, -y / r2, rtol=2e-5, atol=1e-6)


def test_computed_once_is_the_identity_bit_for_bit():
    f = np.array([0.0, -0.0, 1.5, -2.25e-30, 3e38, np.inf, -np.inf, np.nan], np.float32)
    got = np.asarray(jax.jit(computed_once)(f))
    assert got.dtype == f.dtype and (got.view(np.int32)[:-1] == f.view(np.int32)[:-1]).all()
    assert np.isnan(got[-1])
    i = np.array([0, 1, -1, 15, 2 ** 24, -(2 ** 24), 2 ** 24 + 1, 2 ** 31 - 1, -(2 ** 31),
                  -123456789, 65535, 65536, -65536], np.int32)
    assert (np.asarray(jax.jit(computed_once)(i)) == i).all()
    u = np.array([0, 1, 2 ** 32 - 1, 2 ** 31, 123456789], np.uint32)
    got = np.asarray(jax.jit(computed_once)(u))
    assert got.dtype == u.dtype and (got == u).all()
    r = np.random.default_rng(0).integers(-(2 ** 31), 2 ** 31, 10_000).astype(np.int32)
    assert (np.asarray(jax.jit(computed_once)(r)) == r).all()
    h = np.array([-32768, 32767, 7], np.int16)
    assert (np.asarray(jax.jit(computed_once)(h)) == h).all()
    b = np.array([True, False])
    assert (np.asarray(jax.jit(computed_once)(b)) == b).all()


def _copies(fn, x):
    """How many of the compiled program's fused computations hold the marker constant."""
    text = jax.jit(fn).lower(x).compile().as_text()
    bodies = text.split("\n\n")
    return sum("1.2345" in b for b in bodies if "fused_computation" in b or "fusion" in b)


def test_computed_once_stops_xla_recomputing_a_chain_in_each_consumer():
    x = jnp.zeros((64, 64), jnp.float32)

    def consumers(once):
        def fn(a):
            chain = jnp.where(a > 0, a * 1.2345 + 1.0, a - 1.0)
            if once:
                chain = computed_once(chain)
            # Four shifted reads, as a stencil makes them.
            return [jnp.roll(chain, s, axis=ax) * (s + 2) for s in (1, -1) for ax in (0, 1)]
        return fn

    assert _copies(consumers(False), x) > 1  # what XLA does on its own (else: nothing to fix)
    assert _copies(consumers(True), x) == 1


def test_short_axis_helpers_match_the_reductions_they_replace():
    from broccoli_jax.geometry.fastmath import dot3, max_of, min_of, norm3, stack_last

    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 7, 3)).astype(np.float32)
    b = rng.normal(size=(5, 7, 3)).astype(np.float32)
    a[0, 0, 1] = np.nan  # NaN propagates as through the reductions
    np.testing.assert_allclose(np.asarray(jax.jit(dot3)(a, b)), (a * b).sum(-1), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(jax.jit(norm3)(a)), np.linalg.norm(a, axis=-1),
                               rtol=1e-6)
    assert np.isnan(np.asarray(norm3(a))[0, 0])
    planes = [rng.normal(size=(4, 6)).astype(np.float32) for _ in range(8)]
    planes[2][1, 1] = np.nan
    planes[5][0, 0] = -0.0
    stacked = np.stack(planes)
    got_min = np.asarray(jax.jit(min_of)(planes))
    np.testing.assert_array_equal(got_min, np.min(stacked, 0))  # NaN where numpy's is
    np.testing.assert_array_equal(np.asarray(jax.jit(max_of)(planes)), np.max(stacked, 0))
    for n in (1, 2, 3, 8):
        got = np.asarray(jax.jit(stack_last)(planes[:n]))
        want = np.stack(planes[:n], -1)
        assert got.shape == want.shape
        assert (got.view(np.int32) == want.view(np.int32)).all()  # bit for bit, NaN and -0


def test_profile_script_reports_the_operations(capsys):
    import runpy
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "profile_ops.py"
    main = runpy.run_path(str(script))["main"]
    # Every operation is listed (--top over their count): which ones make a one-run top 3
    # depends on the machine's timing, so CI once saw a top 3 without the gather.
    assert main(["--program", "normals", "--runs", "1", "--top", "100000"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "wall median" in out[0]
    rows = out[out.index(next(line for line in out if line.startswith("ms/run  calls"))) + 1:]
    assert any("gather" in row.split()[2] for row in rows)  # the summed-area table's corners
    assert any("jit(normals)" in row for row in rows)
    ms = [float(row.split()[0]) for row in rows]
    assert ms == sorted(ms, reverse=True) and len(rows) > 3


@pytest.mark.slow
def test_profile_script_profiles_the_tracker_step(capsys):
    """``--program tracker`` (README, "Particles and running times"): the bench's step,
    whose windows' VFH shows as its own stage."""
    import runpy
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "profile_ops.py"
    main = runpy.run_path(str(script))["main"]
    assert main(["--program", "tracker", "--runs", "1", "--top", "3"]) == 0
    out = capsys.readouterr().out
    assert "tracker on" in out and "vfh_points" in out
