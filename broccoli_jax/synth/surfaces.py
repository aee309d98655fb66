"""Dense surface samples of heads (domes of florets) and leaves (curved blades).

Each function turns one row of a Field table into world-space samples spaced
``spacing`` metres apart, fine enough that every pixel they cover receives at least
one sample. Returns ``(points f32[n, 3], rgb u8[n, 3])``.
"""

from __future__ import annotations

import numpy as np

from broccoli_jax.synth.noise import value_noise

__all__ = ["head_surface", "head_samples", "leaf_samples"]

_GOLDEN = np.pi * (3.0 - np.sqrt(5.0))


def head_surface(heads: dict, i: int, x, y):
    """Height (m above soil) of head ``i``'s smooth dome at ``(x, y)``; -inf outside."""
    dx, dy = x - heads["x"][i], y - heads["y"][i]
    rho2 = (dx * dx + dy * dy) / heads["radius"][i] ** 2
    c = heads["dome"][i]
    z = heads["top"][i] - c + c * np.sqrt(np.clip(1.0 - rho2, 0.0, None))
    return np.where(rho2 < 1.0, z, -np.inf)


def head_samples(heads: dict, i: int, spacing: float):
    """A head as a dome of florets laid out on a Fibonacci spiral (phyllotaxis)."""
    r, c, top = heads["radius"][i], heads["dome"][i], heads["top"][i]
    n_flor, seed = int(heads["florets"][i]), int(heads["seed"][i])
    g = np.arange(-r, r + spacing, spacing)
    lx, ly = np.meshgrid(g, g)
    rho = np.hypot(lx, ly)
    keep = rho < 0.985 * r
    lx, ly, rho = lx[keep], ly[keep], rho[keep]
    k = np.arange(n_flor) + 0.5
    fr = 0.96 * r * np.sqrt(k / n_flor)
    fa = k * _GOLDEN
    fx, fy = fr * np.cos(fa), fr * np.sin(fa)
    d2 = (lx[:, None] - fx[None]) ** 2 + (ly[:, None] - fy[None]) ** 2
    nearest = np.argmin(d2, axis=1)
    d = np.sqrt(d2[np.arange(lx.size), nearest])
    floret_r = 1.1 * r / np.sqrt(n_flor)
    amp = 0.35 * floret_r
    bump = amp * np.sqrt(np.clip(1.0 - (d / (1.25 * floret_r)) ** 2, 0.0, None))
    beads = 0.0012 * value_noise(lx, ly, 0.0035, seed)
    dome = c * np.sqrt(np.clip(1.0 - (rho / r) ** 2, 0.0, None))
    z = top - c + dome + bump + beads - amp
    pts = np.stack([heads["x"][i] + lx, heads["y"][i] + ly, z], axis=-1)

    base = np.array([78.0, 108.0, 62.0]) if heads["immature"][i] else np.array([52.0, 84.0, 50.0])
    rng = np.random.default_rng(seed)
    tint = rng.uniform(0.85, 1.15, size=(n_flor, 3))[nearest]
    shade = 0.55 + 0.45 * (bump / max(amp, 1e-9))  # crevices between florets are darker
    rim = 0.75 + 0.25 * np.sqrt(np.clip(1 - (rho / r) ** 2, 0, None))
    rgb = base * tint * (shade * rim)[:, None] + rng.normal(0, 4, (lx.size, 3))
    return pts.astype(np.float32), np.clip(rgb, 0, 255).astype(np.uint8)


RIM_MARGIN = 0.015  # m beyond a head's rim where a leaf keeps its depth step


def _clear_heads(x, y, z, heads: dict, *, own: int, over: bool, seed: int):
    """Keeps a leaf off every head it passes: above it by 2.5-4.5 cm, or 2 cm under it.

    Leaves never pierce heads, and where one crosses a head, or passes within
    RIM_MARGIN of its rim, there is a depth step larger than the 2% edge threshold
    (1.5 cm at 0.75 m): the thesis's heads were separable by their depth edges. A
    wrapper leaf (``over``) crosses its own head; any other leaf passes under its own
    head and over or under a neighbour's, whichever its mean height there is nearer.
    """
    if heads["x"].size == 0:
        return z
    reach = heads["radius"] + RIM_MARGIN
    near = np.flatnonzero((heads["x"] + reach > x.min()) & (heads["x"] - reach < x.max())
                          & (heads["y"] + reach > y.min()) & (heads["y"] - reach < y.max()))
    clearance = 0.025 + 0.02 * ((seed % 1009) / 1009.0)
    for i in near:
        r = heads["radius"][i]
        rho = np.hypot(x - heads["x"][i], y - heads["y"][i])
        inside = rho < r + RIM_MARGIN
        if not inside.any():
            continue
        rim = heads["top"][i] - heads["dome"][i]
        surface = np.where(rho < r, head_surface(heads, i, x, y), rim)
        if i == own:
            above = over
        else:
            above = np.mean(z[inside] - surface[inside]) > 0
        if above:
            z = np.where(inside, np.maximum(z, surface + clearance), z)
        else:
            z = np.where(inside, np.minimum(z, surface - 0.02), z)
    return z


def leaf_samples(leaves: dict, j: int, spacing: float, *, soil_at, heads: dict):
    """A leaf: petiole then a lobed, arched blade whose midrib rises and droops.

    The blade drapes over the head it grows against and rests on the soil rather
    than passing through either.
    """
    length, width = leaves["length"][j], leaves["width"][j]
    seed = int(leaves["seed"][j])
    ns = max(int(np.ceil(length / spacing)), 8)
    nw = max(int(np.ceil(width / spacing)), 4)
    s, w = np.meshgrid(np.linspace(0, 1, ns), np.linspace(-1, 1, nw), indexing="ij")
    s_p = 0.22  # the petiole's share of the length
    blade = np.clip((s - s_p) / (1 - s_p), 0, 1)
    lobes = 1.0 + 0.12 * np.sin(2 * np.pi * 3.5 * s + 7.0 * (seed % 97) / 97.0)
    half = np.where(s < s_p, 0.006, 0.5 * width * np.sin(np.pi * blade) ** 0.55 * lobes)
    half = np.maximum(half, 0.006 * (s < s_p + 0.05))
    lateral = w * 0.5 * width  # sample on the widest blade, then cut to the outline
    keep = np.abs(lateral) <= half
    s, w, lateral = s[keep], w[keep], lateral[keep]

    az, bend = leaves["azimuth"][j], leaves["bend"][j]
    along = length * s
    ax, ay = np.cos(az), np.sin(az)
    bx, by = -ay, ax
    off = lateral + bend * length * s * s
    x = leaves["x"][j] + along * ax + off * bx
    y = leaves["y"][j] + along * ay + off * by
    rise, droop, arch = leaves["rise"][j], leaves["droop"][j], leaves["arch"][j]
    z = (leaves["z"][j] + length * (rise * s - droop * s * s)
         - arch * lateral * lateral / max(width, 1e-6)
         + 0.004 * value_noise(x, y, 0.03, seed)
         + 0.0025 * np.clip(1 - np.abs(lateral) / 0.005, 0, None))  # the midrib stands up
    z = _clear_heads(x, y, z, heads, own=int(leaves["head"][j]), over=bool(leaves["over"][j]),
                     seed=seed)
    z = np.maximum(z, soil_at(x, y) + 0.004)
    pts = np.stack([x, y, z], axis=-1)

    rng = np.random.default_rng(seed)
    tint = leaves["tint"][j]
    base = (1 - 0.5 * tint ** 3) * np.array([86.0, 122.0, 112.0]) \
        + 0.5 * tint ** 3 * np.array([138.0, 142.0, 86.0])  # older leaves yellow
    midrib = np.clip(1 - np.abs(lateral) / 0.004, 0, 1)[:, None]
    rgb = (1 - midrib) * base + midrib * np.array([168.0, 182.0, 158.0])
    light = 0.7 + 1.3 * np.clip(z, 0, 0.35)[:, None]  # nearer the lamps is brighter
    rgb = rgb * light + rng.normal(0, 5, (s.size, 3))
    return pts.astype(np.float32), np.clip(rgb, 0, 255).astype(np.uint8)
