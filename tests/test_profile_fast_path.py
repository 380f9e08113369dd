"""The stripe profile evaluations' fast paths (issue 23: a sum instead of a mask, slices
instead of masks over the whole profile, plain Python for a few small medians, partitions
in place) give what a plain numpy statement of the same algorithm gives: np.percentile,
np.median, boolean masks over the whole profile, the Tukey re-weighting by explicit sums.
Edges and step heights are the same floats; angles agree to rounding (the fast line fit
adds its sums in another order)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsd.evaluation.profile import base_line_angle, edge_position, step_height


def _median(values) -> float:
    return float(np.median(values))


def _valid(x, z):
    x, z = np.asarray(x, float), np.asarray(z, float)
    keep = np.isfinite(x) & np.isfinite(z)
    order = np.argsort(x[keep], kind="stable")
    return x[keep][order], z[keep][order]


def _step(xs, zs, min_step=1.0, plateau=5.0, window=10):
    """(corner x, near z, far z, corner index, mask of the points near it) or None."""
    if len(xs) < 4:
        return None
    low, high = np.percentile(zs, [2, 98])
    if high - low < min_step:
        return None
    near = zs < (low + high) / 2
    changes = np.flatnonzero(near[1:] != near[:-1])
    if not len(changes):
        return None
    contrast = [
        abs(_median(zs[max(c + 1 - window, 0) : c + 1]) - _median(zs[c + 1 : c + 1 + window]))
        for c in changes
    ]
    i = int(changes[int(np.argmax(contrast))])
    corner = i if near[i] else i + 1
    close = np.abs(xs - xs[corner]) <= plateau
    if not (close & near).any() or not (close & ~near).any():
        return None
    near_z, far_z = _median(zs[close & near]), _median(zs[close & ~near])
    if far_z - near_z < min_step:
        return None
    return float(xs[corner]), near_z, far_z, corner, close


def _edge(x, z) -> float:
    xs, zs = _valid(x, z)
    found = _step(xs, zs)
    if found is None:
        return math.nan
    _, low, high, i, close = found
    margin = 0.2 * (high - low)
    wall = close & (zs > low + margin) & (zs < high - margin)
    if np.count_nonzero(wall) >= 2:
        return _median(xs[wall])
    beyond = []
    for step in (-1, +1):  # past the spots on the face, the first spot must be far plateau
        k = i + step
        while 0 <= k < len(xs) and low + margin < zs[k] < high - margin:
            k += step
        if 0 <= k < len(xs) and abs(zs[k] - high) < margin:
            beyond.append(k)
    if not beyond:
        return math.nan
    steps = np.diff(xs[close & (np.abs(zs - low) < margin)])
    steps = steps[steps > 0]
    spacing = _median(steps) if len(steps) else 0.0
    return float(xs[i] + np.sign(xs[beyond[0]] - xs[i]) * spacing / 2)


def _height(x, z) -> float:
    found = _step(*_valid(x, z))
    return math.nan if found is None else found[2] - found[1]


def _angle(x, z) -> float:
    xs, z = _valid(x, z)
    if len(xs) < 20 or not xs[-1] > xs[0]:
        return math.nan
    x = xs - xs.mean()
    # start: Siegel's repeated median slope of 32 evenly spread points
    pick = np.unique(np.linspace(0, len(x) - 1, min(len(x), 32)).astype(int))
    px, pz = x[pick], z[pick]
    per_point = []
    for i in range(len(px)):
        slopes = [(pz[j] - pz[i]) / (px[j] - px[i]) for j in range(len(px)) if px[j] != px[i]]
        per_point.append(_median(slopes) if slopes else math.nan)
    finite = [s for s in per_point if math.isfinite(s)]
    b = _median(finite) if finite else 0.0
    every = max(1, len(x) // 320)
    a = _median(z[::every] - b * x[::every])
    r = z[::every] - a - b * x[::every]
    scale = max(1.4826 * _median(np.abs(r - _median(r))), 1e-9 * (1.0 + np.abs(z).max()))
    for _ in range(8):  # Tukey's bisquare, 4.685 scales
        u = (z - a - b * x) / (4.685 * scale)
        w = np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)
        if np.count_nonzero(w) < len(z) / 2:
            return math.nan
        sw, sx, sz = w.sum(), (w * x).sum(), (w * z).sum()
        sxx, sxz = (w * x * x).sum(), (w * x * z).sum()
        b_new = (sw * sxz - sx * sz) / (sw * sxx - sx * sx)
        a_new = (sz - b_new * sx) / sw
        done = abs(b_new - b) <= 1e-6 + 1e-5 * abs(b) and abs(a_new - a) <= 1e-3
        a, b = a_new, b_new
        if done:
            break
    return math.degrees(math.atan(b))


def _profiles(seed: int, count: int = 60):
    """Lap joints and steps of many sizes: noise, spikes, missing points, infinities,
    repeated and unsorted x, flat profiles, spots on the step's wall."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        n = int(rng.choice([3, 5, 12, 25, 40, 100, 333, 1280]))
        if rng.random() < 0.5:
            x = np.linspace(-32.0, 32.0, n)
        else:
            x = np.sort(rng.uniform(-32.0, 32.0, n))
        edge = rng.uniform(-36.0, 36.0)
        base = 100.0 + rng.uniform(-0.1, 0.1) * x
        z = np.where(x < edge, base, 100.0 - rng.uniform(0.0, 30.0))
        z = z + rng.uniform(0.0, 0.5) * rng.standard_normal(n)
        if rng.random() < 0.4:
            z[rng.choice(n, min(n, 5))] += rng.uniform(-30.0, 30.0)
        if rng.random() < 0.3:
            z[rng.choice(n, min(n, 20))] = np.nan
        if rng.random() < 0.1:
            x[rng.choice(n, min(n, 3))] = np.inf
        if rng.random() < 0.2:
            x = np.round(x)  # repeated x values
        if rng.random() < 0.1:
            z[:] = 50.0
        if rng.random() < 0.15:
            z[(x > edge - 0.3) & (x < edge + 0.3)] = 90.0
        if rng.random() < 0.2:
            order = rng.permutation(n)
            x, z = x[order], z[order]
        yield x, z


def _same(ours: float, reference: float) -> bool:
    return (math.isnan(ours) and math.isnan(reference)) or ours == reference


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # repeated x: slopes of 0/0
@pytest.mark.parametrize("seed", range(8))
def test_the_fast_profile_evaluations_give_what_plain_numpy_gives(seed):
    found = {"edge": 0, "angle": 0}
    for x, z in _profiles(seed):
        edge, reference = edge_position(x, z).value, _edge(x, z)
        assert _same(edge, reference), (edge, reference)
        assert _same(step_height(x, z).value, _height(x, z))
        angle, reference = base_line_angle(x, z).value, _angle(x, z)
        assert math.isnan(angle) == math.isnan(reference), (angle, reference)
        if not math.isnan(angle):
            assert angle == pytest.approx(reference, abs=1e-9)
        found["edge"] += not math.isnan(edge)
        found["angle"] += not math.isnan(angle)
    assert min(found.values()) >= 5  # the comparison saw values, not only missing ones


def test_a_profile_of_unequal_lengths_is_refused_as_before():
    with pytest.raises((ValueError, IndexError)):
        edge_position(np.arange(10.0), np.arange(5.0))


def test_a_repeated_x_grid_gives_what_a_fresh_grid_gives():
    """What is kept of the last x grid (sortedness, centring, the start's differences)
    gives the same values as working it out again, and an x changed in place between
    profiles is not mistaken for the kept one."""
    from vsd.evaluation import profile

    rng = np.random.default_rng(23)
    x = np.linspace(-32.0, 32.0, 1280)
    for k in range(40):
        z = np.where(x < rng.uniform(-20.0, 20.0), 100.0 + 0.05 * x, 80.0)
        z = z + 0.01 * rng.standard_normal(len(x))
        z[rng.choice(len(x), 5, replace=False)] += 20.0
        if k % 3 == 0:
            z[rng.choice(len(x), 30, replace=False)] = np.nan
        if k % 5 == 0:
            x[rng.integers(len(x))] += 1e-3  # the same array, another grid
        kept = edge_position(x, z).value, base_line_angle(x, z).value
        profile._grid = (b"", {})
        fresh = edge_position(x, z).value
        profile._grid = (b"", {})
        fresh = fresh, base_line_angle(x, z).value
        assert all(_same(a, b) for a, b in zip(kept, fresh, strict=True)), (kept, fresh)
        assert _same(kept[0], _edge(x, z))
        assert kept[1] == pytest.approx(_angle(x, z), abs=1e-9)
