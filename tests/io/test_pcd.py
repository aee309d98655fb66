"""PCD reading and writing: real frames, round trips, bad input, header fuzzing."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from broccoli_jax import Cloud, PCDError, read_pcd, read_pcd_header, write_pcd
from broccoli_jax.io import FrameWarning, iter_frames, list_frames, parse_pcd_header
from tests.io.pcd_reference import decode, unpack_rgb

HEADER = """# .PCD v0.7
VERSION 0.7
FIELDS {fields}
SIZE {sizes}
TYPE {types}
COUNT {counts}
WIDTH {w}
HEIGHT {h}
VIEWPOINT 0 0 0 1 0 0 0
POINTS {n}
DATA {data}
"""


def header(fields="x y z", sizes="4 4 4", types="F F F", counts="1 1 1", w=4, h=3, n=None,
           data="ascii"):
    return HEADER.format(fields=fields, sizes=sizes, types=types, counts=counts, w=w, h=h,
                         n=w * h if n is None else n, data=data)


def check_against_reference(path, cloud):
    """The cloud equals what the independent numpy/LZF decoder finds in the file."""
    hdr, pts = decode(path)
    h, w = int(hdr["HEIGHT"][0]), int(hdr["WIDTH"][0])
    assert cloud.shape == (h, w)
    xyz = np.stack([pts["x"][:, 0], pts["y"][:, 0], pts["z"][:, 0]], -1).reshape(h, w, 3)
    np.testing.assert_array_equal(np.asarray(cloud.xyz), xyz)  # NaN == NaN here
    colour = "rgba" if "rgba" in pts.dtype.names else "rgb"
    np.testing.assert_array_equal(np.asarray(cloud.rgb),
                                  unpack_rgb(pts[colour][:, 0]).reshape(h, w, 3))
    if "label" in pts.dtype.names:
        np.testing.assert_array_equal(np.asarray(cloud.label), pts["label"][:, 0].reshape(h, w))


# --- real frames ---------------------------------------------------------------------------

def test_real_mosd_frame_in_test_data(test_data):
    path = test_data / "mosd" / "test30.pcd"
    hdr = read_pcd_header(path)
    assert hdr.fields == ("label", "x", "y", "z", "rgba") and hdr.data == "binary_compressed"
    cloud = read_pcd(path)
    assert cloud.shape == (480, 640)
    assert cloud.xyz.dtype == np.float32 and cloud.label.dtype == np.int32
    check_against_reference(path, cloud)
    xyz, label = np.asarray(cloud.xyz), np.asarray(cloud.label)
    nan = ~np.isfinite(xyz[..., 2])
    assert 0.05 < nan.mean() < 0.9
    # mOSD: label 0 marks exactly the NaN points; objects are labelled >= 20.
    np.testing.assert_array_equal(label == 0, nan)
    assert label.max() >= 20


def test_real_pcl_frames(shared_data):
    for path in sorted((shared_data / "pcl_test").glob("*.pcd")):
        cloud = read_pcd(path)
        assert cloud.shape == (480, 640), path
        check_against_reference(path, cloud)


def test_every_shared_mosd_frame_loads(shared_data):
    frames = list_frames(shared_data / "mosd" / "test") + list_frames(shared_data / "mosd" / "learn")
    assert len(frames) >= 40
    for path in frames[::5]:
        cloud = read_pcd(path)
        check_against_reference(path, cloud)
        label = np.asarray(cloud.label)
        assert ((label == 0) == ~np.isfinite(np.asarray(cloud.xyz)[..., 2])).all(), path


# --- round trips ---------------------------------------------------------------------------

@st.composite
def clouds(draw):
    h = draw(st.integers(2, 9))
    w = draw(st.integers(1, 11))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 2, (h, w, 3)).astype(np.float32)
    xyz[rng.random((h, w)) < draw(st.floats(0, 1))] = np.nan
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    label = rng.integers(0, draw(st.sampled_from([1, 3, 2**31 - 1])), (h, w)).astype(np.int32)
    return Cloud.from_xyz(xyz, rgb, label)


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cloud=clouds())
def test_write_read_round_trip(tmp_path, data, cloud):
    path = write_pcd(tmp_path / f"c_{data}.pcd", cloud, data=data)
    back = read_pcd(path)
    np.testing.assert_array_equal(np.asarray(back.xyz), np.asarray(cloud.xyz))
    np.testing.assert_array_equal(np.asarray(back.rgb), np.asarray(cloud.rgb))
    np.testing.assert_array_equal(np.asarray(back.label), np.asarray(cloud.label))
    hdr = read_pcd_header(path)
    assert (hdr.height, hdr.width, hdr.data) == (*cloud.shape, data)
    if data != "ascii":
        check_against_reference(path, back)


def test_real_frame_round_trip(tmp_path, test_data):
    cloud = read_pcd(test_data / "mosd" / "test30.pcd")
    for data in ("binary", "binary_compressed"):
        back = read_pcd(write_pcd(tmp_path / f"t_{data}.pcd", cloud, data=data))
        for a, b in ((back.xyz, cloud.xyz), (back.rgb, cloud.rgb), (back.label, cloud.label)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_field_order_and_packed_float_rgb(tmp_path):
    # label first, rgb packed into a float, as PCL writes PointXYZRGBL with FIELDS reordered.
    rows = []
    expect_rgb, expect_label, expect_xyz = [], [], []
    for i in range(12):
        r, g, b = (17 * i) % 256, (53 * i) % 256, (91 * i) % 256
        packed = struct.unpack("<f", struct.pack("<I", (r << 16) | (g << 8) | b))[0]
        xyz = (np.nan, np.nan, np.nan) if i == 5 else (0.1 * i, -0.2 * i, 1.0 + i)
        rows.append(f"{i + 20} {xyz[0]} {xyz[1]} {xyz[2]} {packed!r}")
        expect_rgb.append((r, g, b))
        expect_label.append(i + 20)
        expect_xyz.append(xyz)
    text = header("label x y z rgb", "4 4 4 4 4", "U F F F F", "1 1 1 1 1") + "\n".join(rows)
    (tmp_path / "f.pcd").write_text(text + "\n")
    cloud = read_pcd(tmp_path / "f.pcd")
    assert cloud.shape == (3, 4)
    np.testing.assert_allclose(np.asarray(cloud.xyz).reshape(-1, 3), np.array(expect_xyz),
                               rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(cloud.rgb).reshape(-1, 3), expect_rgb)
    np.testing.assert_array_equal(np.asarray(cloud.label).ravel(), expect_label)


def test_write_is_atomic(tmp_path, test_data, monkeypatch):
    cloud = read_pcd(test_data / "mosd" / "test30.pcd")
    target = tmp_path / "out.pcd"
    write_pcd(target, cloud)
    before = target.read_bytes()
    import broccoli_jax.io.pcd as pcd

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(pcd, "_organise_header", boom)
    with pytest.raises(OSError, match="disk full"):
        write_pcd(target, Cloud.from_xyz(np.zeros((2, 2, 3))))
    assert target.read_bytes() == before  # the old file survives whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.pcd"]  # no temp left


# --- bad input -----------------------------------------------------------------------------

def test_missing_file(tmp_path):
    with pytest.raises(PCDError, match=r"nope\.pcd: no such file"):
        read_pcd(tmp_path / "nope.pcd")


def test_truncated_binary(tmp_path, test_data):
    cloud = read_pcd(test_data / "mosd" / "test30.pcd")
    for data in ("binary", "binary_compressed"):
        path = write_pcd(tmp_path / f"{data}.pcd", cloud, data=data)
        raw = path.read_bytes()
        path.write_bytes(raw[: len(raw) * 2 // 3])
        with pytest.raises(PCDError, match=rf"{data}\.pcd: truncated"):
            read_pcd(path)


def test_truncated_ascii(tmp_path):
    body = "\n".join("1 2 3" for _ in range(7))  # 7 of 12 points
    (tmp_path / "a.pcd").write_text(header() + body + "\n")
    with pytest.raises(PCDError, match=r"a\.pcd: truncated: DATA ascii holds 7 rows, the header promises 12"):
        read_pcd(tmp_path / "a.pcd")


def test_points_disagree_with_grid(tmp_path):
    (tmp_path / "p.pcd").write_text(header(n=13) + "1 2 3\n" * 13)
    with pytest.raises(PCDError, match=r"p\.pcd: POINTS 13 disagrees with WIDTH x HEIGHT = 4 x 3"):
        read_pcd(tmp_path / "p.pcd")


def test_unorganised_refused_unless_allowed(tmp_path):
    (tmp_path / "u.pcd").write_text(header(w=5, h=1) + "1 2 3\n" * 5)
    with pytest.raises(PCDError, match=r"u\.pcd: unorganised cloud \(WIDTH 5, HEIGHT 1\)"):
        read_pcd(tmp_path / "u.pcd")
    assert read_pcd(tmp_path / "u.pcd", require_organized=False).shape == (1, 5)


@pytest.mark.parametrize("kw, message", [
    ({"data": "binary_lz4"}, "unknown DATA 'binary_lz4'"),
    ({"types": "F F Q"}, "unknown TYPE 'Q' for field 'z'"),
    ({"sizes": "4 4 3"}, "field 'z': TYPE F cannot have SIZE 3"),
    ({"fields": "x y"}, "SIZE has 3 entries but FIELDS has 2"),
    ({"fields": "x y q"}, "no 'z' field"),
    ({"w": "four"}, "WIDTH must hold integers"),
])
def test_bad_headers(tmp_path, kw, message):
    (tmp_path / "bad.pcd").write_text(header(**kw) + "1 2 3\n" * 12)
    with pytest.raises(PCDError, match=rf"bad\.pcd: .*{message}"):
        read_pcd(tmp_path / "bad.pcd")


def test_not_a_pcd(tmp_path):
    (tmp_path / "img.pcd").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    with pytest.raises(PCDError, match=r"img\.pcd: not a PCD file"):
        read_pcd(tmp_path / "img.pcd")


def test_folder_errors_and_skips(tmp_path, test_data):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        list_frames(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty: no frames matching '\*\.pcd'"):
        list_frames(tmp_path / "empty")
    good = read_pcd(test_data / "mosd" / "test30.pcd")
    folder = tmp_path / "seq"
    for i in (1, 2, 10):
        write_pcd(folder / f"frame{i}.pcd", good, data="binary")
    (folder / "frame3.pcd").write_text(header(n=13))  # bad: reported and skipped
    errors = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        names = [p.name for p, _ in iter_frames(folder, errors=errors)]
    assert names == ["frame1.pcd", "frame2.pcd", "frame10.pcd"]  # natural order
    assert len(errors) == 1 and "frame3.pcd" in str(errors[0])
    assert any(issubclass(w.category, FrameWarning) and "frame3.pcd" in str(w.message)
               for w in caught)


# --- header fuzzing ------------------------------------------------------------------------

_KEYS = ["VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS",
         "DATA", "#", "JUNK"]
_TOKENS = ["x", "y", "z", "rgb", "label", "_", "F", "U", "I", "Q", "1", "4", "8", "3", "0", "-1",
           "640", "480", "307200", "ascii", "binary", "binary_compressed", "nan", "1e9", "0.7"]


@st.composite
def header_texts(draw):
    lines = draw(st.lists(st.tuples(st.sampled_from(_KEYS),
                                    st.lists(st.sampled_from(_TOKENS), max_size=6)),
                          max_size=14))
    return "\n".join(" ".join([k, *v]) for k, v in lines).encode()


def _check_parse(raw: bytes):
    try:
        hdr = parse_pcd_header(raw, "fuzz.pcd")
    except PCDError as err:
        assert str(err).startswith("fuzz.pcd: ")
        return
    # Whatever parses is self-consistent.
    assert hdr.points == hdr.width * hdr.height and hdr.width >= 1 and hdr.height >= 1
    assert len(hdr.fields) == len(hdr.sizes) == len(hdr.types) == len(hdr.counts)
    assert {"x", "y", "z"} <= set(hdr.fields)
    assert hdr.data in ("ascii", "binary", "binary_compressed")
    assert 0 <= hdr.data_offset <= len(raw)


@settings(max_examples=400, deadline=200)
@given(header_texts())
def test_fuzz_structured_headers(raw):
    _check_parse(raw)


@settings(max_examples=300, deadline=200)
@given(st.binary(max_size=2048))
def test_fuzz_random_bytes(raw):
    _check_parse(raw)


@settings(max_examples=300, deadline=200)
@given(st.integers(0, 400), st.binary(min_size=1, max_size=8))
def test_fuzz_mutated_real_header(pos, junk):
    raw = header(data="binary").encode()
    pos = min(pos, len(raw))
    _check_parse(raw[:pos] + junk + raw[pos:])


def test_valid_header_parses():
    hdr = parse_pcd_header(header(fields="x y z _ _ label", sizes="4 4 4 1 1 4",
                                  types="F F F U U U", counts="1 1 1 1 1 1",
                                  data="binary").encode())
    assert hdr.fields[-1] == "label" and hdr.point_bytes == 18 and hdr.organized
