"""Synthetic field presets standing in for the thesis's datasets (Table 3.1, §3.1.1.1).

Figures marked "thesis" come from Table 3.1 and §3.1.1.1 (frame rate, overlap, field
of view, sensor distance, rows, varieties). The rest are plausible values for a Kinect
v2 over a broccoli crop, chosen so the scenes are as hard as the thesis describes:
leaves reach above the heads, cover some of them, and heads are cut by the border.
"""

from __future__ import annotations

import dataclasses

from broccoli_jax.types import KINECT_V2, Intrinsics

__all__ = ["FieldPreset", "OUT_OF_RANGE", "PRESETS", "get_preset"]


@dataclasses.dataclass(frozen=True)
class FieldPreset:
    """Parameters of a synthetic broccoli field and the sensor passing over it.

    Lengths in metres, angles in degrees. ``distance`` is the mean sensor-to-scene
    depth of Table 3.1; the soil lies ``soil_depth`` below the sensor.
    """

    name: str
    variety: str
    frames: int = 300  # thesis: 300 frames per set
    fps: float = 7.5  # thesis
    overlap: float = 0.95  # thesis: overlap between consecutive frames
    view_width: float = 0.60  # thesis: extent across the rows (image x) with valid depth
    view_height: float = 0.80  # thesis: extent along the travel (image y)
    distance: float = 0.75  # thesis: average distance
    soil_depth: float = 0.86
    tilt_deg: float = 0.0
    bounce: float = 0.0  # m: amplitude of the sensor's height oscillation (a bumpy ride)
    bounce_period: float = 10.0  # frames per oscillation
    rows: tuple[float, ...] = (-0.19, 0.19)  # thesis: two rows (UK), one (Spain)
    plant_spacing: float = 0.34
    head_diameter: tuple[float, float] = (0.10, 0.17)  # harvestable: 10-15 cm (Blok 2020)
    immature_fraction: float = 0.2
    immature_diameter: tuple[float, float] = (0.05, 0.09)
    head_height: tuple[float, float] = (0.14, 0.20)  # head top above the soil
    leaves_per_plant: tuple[int, int] = (7, 11)
    leaf_length: tuple[float, float] = (0.22, 0.40)
    leaf_width: tuple[float, float] = (0.09, 0.16)
    leaf_rise: tuple[float, float] = (0.5, 1.3)  # initial slope of the midrib
    over_head_leaves: float = 0.35  # mean number of leaves arching over each head (UK: few)
    missing_head_fraction: float = 0.08  # plants with no head (bolted, harvested, hidden)
    depth_noise: float = 0.0015  # axial noise (1 sigma) at 0.75 m; grows with range^2
    flying_fraction: float = 0.35  # share of far-side depth-jump pixels that become mixed
    flying_blanked: float = 0.4  # share the sensor's flying-pixel filter blanks (NaN)
    dropout_blobs: float = 6.0  # mean number of elliptical no-return holes per frame
    band_rows: int = 32  # rows with depth but no colour at the top and at the bottom
    intrinsics: Intrinsics = KINECT_V2

    @property
    def step(self) -> float:
        """Travel between consecutive frames in metres: (1 - overlap) x view height."""
        return (1.0 - self.overlap) * self.view_height

    def replace(self, **changes) -> FieldPreset:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["step"] = self.step
        return d


PRESETS: dict[str, FieldPreset] = {
    "uk1": FieldPreset(name="uk1", variety="Ironman", fps=7.5, overlap=0.95),
    "uk2": FieldPreset(name="uk2", variety="Ironman", fps=3.3, overlap=0.90),
    "spain": FieldPreset(
        name="spain", variety="Titanium", fps=6.4, overlap=0.94, view_width=1.10,
        view_height=0.86, distance=0.81, soil_depth=0.91, tilt_deg=4.0, rows=(0.03,),
        plant_spacing=0.36, head_diameter=(0.08, 0.14), immature_fraction=0.25,
        immature_diameter=(0.045, 0.08), head_height=(0.16, 0.22), leaves_per_plant=(9, 14),
        leaf_length=(0.28, 0.48), leaf_width=(0.11, 0.19), leaf_rise=(0.7, 1.5),
        over_head_leaves=1.1,
    ),
}


def _outside(base: str, name: str, **changes) -> FieldPreset:
    return PRESETS[base].replace(name=name, **changes)


# Fields for testing only, each with one thing outside the ranges the three presets
# above span (distance 0.75-0.81 m, heads 8-17 cm, 7-14 leaves, 0.35-1.1 leaves over a
# head, 1.5 mm noise, tilt 0-4 deg; the middle of a changed range lies outside): no model
# should be trained on them.
OUT_OF_RANGE: dict[str, FieldPreset] = {p.name: p for p in (
    _outside("uk1", "high", distance=0.87, soil_depth=0.98),  # camera 12 cm higher
    _outside("uk1", "low", distance=0.66, soil_depth=0.77),  # 9 cm lower
    _outside("uk1", "small", head_diameter=(0.06, 0.09), immature_diameter=(0.03, 0.05)),
    _outside("uk1", "large", head_diameter=(0.17, 0.22)),
    _outside("spain", "dense", leaves_per_plant=(15, 20), over_head_leaves=2.0),
    _outside("uk1", "noisy", depth_noise=0.003, dropout_blobs=14.0, flying_fraction=0.6),
    _outside("uk1", "tilted", tilt_deg=12.0),
)}


def get_preset(name: str) -> FieldPreset:
    """The preset called ``name``: ``uk1``, ``uk2``, ``spain``, or one of the test-only
    ``OUT_OF_RANGE`` fields."""
    try:
        return PRESETS[name] if name in PRESETS else OUT_OF_RANGE[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)} or, "
                         f"for testing, {sorted(OUT_OF_RANGE)}") from None
