"""Relaxed Dubins length against an independent brute force, and the inverse on its branch."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.dubins import SUBSET_MIN, length_behind, path_length_as
from companion.dubins import bearing_for_length, in_region, length_gap, path_length
from sitl.reference_dubins import relaxed_length

REF = Path(__file__).resolve().parent / "data" / "relaxed_dubins_points.csv"  # brute-force reference points


@pytest.mark.parametrize("rho", [0.5, 1.0, 2.0])
def test_dense_grid_matches_brute_force(rho: float) -> None:
    r = np.concatenate([np.linspace(1e-3, 4.0 * rho + 3.0, 55), [1e-4, 2 * rho - 1e-3, 2 * rho + 1e-3]])
    phi = np.concatenate([np.linspace(-np.pi, np.pi, 57), [1e-7, -1e-7, 1e-3, np.pi - 1e-7, -np.pi + 1e-7, np.pi / 2]])
    rr, pp = (a.ravel() for a in np.meshgrid(r, phi))
    # Exactly on the circle r = 2 rho sin|phi| floating-point rounding decides which side a
    # point is on and L jumps there by ~2 pi rho; those points are tested on their own below.
    away = np.abs(rr - 2 * rho * np.sin(np.abs(pp))) > 1e-6
    rr, pp = rr[away], pp[away]
    err = np.abs(path_length(rr, pp, rho) - relaxed_length(rr, pp, rho))
    assert err.max() <= 1e-6, (rr[err.argmax()], pp[err.argmax()], err.max())


@pytest.mark.parametrize("rho", [0.5, 1.0, 2.0])
def test_region_boundary_from_both_sides(rho: float) -> None:
    p = np.array([0.2, 0.7, 1.2, np.pi / 2, 2.0, 2.8])
    on = 2 * rho * np.sin(p)
    for r in (on * (1 + 1e-4), on * (1 - 1e-4)):
        # Next to the circle the two CS circles nearly coincide and the six-word lengths swing
        # within a sliver of terminal headings: the brute force needs a fine heading grid.
        err = np.abs(path_length(r, p, rho) - relaxed_length(r, p, rho, n_grid=40000))
        assert err.max() <= 1e-6
    # On the circle a single arc of 2p reaches the target (the open-D correction).
    assert np.allclose(path_length(on, p, rho), 2 * rho * p, atol=1e-9)
    assert not np.any(in_region(on, p, rho))
    # Just inside with p < pi/2 the UAV must turn away first: a jump of nearly 2 pi rho.
    inside = path_length(on[:3] * (1 - 1e-6), p[:3], rho)
    assert np.all(inside - 2 * rho * p[:3] > rho * (2 * np.pi - 4 * p[:3]))


def test_reference_points() -> None:
    rows = list(csv.DictReader(REF.open()))
    assert len(rows) >= 20
    for row in rows:
        r, phi, rho, want = (float(row[k]) for k in ("r_m", "phi_rad", "rho_m", "L_m"))
        assert path_length(r, phi, rho) == pytest.approx(want, abs=1e-9)
        assert path_length(np.array([r]), np.array([phi]), rho)[0] == pytest.approx(want, abs=1e-9)


@given(st.floats(1e-6, 1e4), st.floats(0.01, 100.0))
def test_straight_ahead_is_exactly_r(r: float, rho: float) -> None:
    assert path_length(r, 0.0, rho) == r
    assert path_length(np.array([r]), np.array([0.0]), rho)[0] == r


@given(st.floats(0.0, 50.0), st.floats(-math.pi, math.pi), st.floats(0.1, 5.0))
def test_mirror_symmetry_and_scalar_array_agree(r: float, phi: float, rho: float) -> None:
    a = path_length(r, phi, rho)
    assert a == pytest.approx(path_length(r, -phi, rho), abs=1e-12)
    assert a == pytest.approx(float(path_length(np.array([r]), np.array([phi]), np.array([rho]))[0]), abs=1e-12)
    assert a >= r - 1e-12  # never shorter than the straight line


def test_at_the_target_and_just_off_it() -> None:
    assert path_length(0.0, 1.0, 1.0) == 0.0
    assert path_length(1e-9, 1.0, 1.0) == pytest.approx(2 * math.pi, abs=1e-6)
    assert path_length(1e-9, 0.0, 1.0) == 1e-9


@settings(max_examples=300)
@given(st.floats(0.01, 30.0), st.floats(0.0, math.pi), st.floats(0.2, 4.0))
def test_inverse_round_trip_on_feasible_branch(r: float, p: float, rho: float) -> None:
    if in_region(r, p, rho):
        return
    length = path_length(r, p, rho)
    got = bearing_for_length(r, length, rho)
    assert path_length(r, got, rho) == pytest.approx(length, abs=1e-8)
    assert not in_region(r, got, rho) or r < 2 * rho  # stays on the feasible branch


def test_inverse_clamps_and_gap() -> None:
    rho = 1.0
    assert bearing_for_length(3.0, 2.0, rho) == 0.0
    assert bearing_for_length(3.0, 100.0, rho) == math.pi
    r = 1.0  # p_b = pi / 6, gap (pi / 3, 5 pi / 3)
    lo, hi = length_gap(r, rho)
    assert lo == pytest.approx(math.pi / 3) and hi == pytest.approx(5 * math.pi / 3)
    assert bearing_for_length(r, 3.0, rho) == pytest.approx(math.pi - math.pi / 6)
    got = bearing_for_length(r, 1.02, rho)
    assert 0 < got <= math.pi / 6 + 1e-12 and path_length(r, got, rho) == pytest.approx(1.02, abs=1e-8)
    lo, hi = length_gap(5.0, rho)
    assert lo == hi == 5.0


def test_inverse_vectorised_matches_scalar() -> None:
    rng = np.random.default_rng(3)
    r = rng.uniform(0.05, 12.0, 500)
    length = r + rng.uniform(0.0, 10.0, 500)
    vec = bearing_for_length(r, length, 1.0)
    for i in range(0, 500, 25):
        assert vec[i] == pytest.approx(bearing_for_length(float(r[i]), float(length[i]), 1.0), abs=1e-7)


def test_length_on_the_flown_branch_is_continuous_across_the_d_boundary() -> None:
    """Just inside D, CS continued is the arc 2 rho p (what a UAV still turning towards flies);
    CC there is about 2 pi rho longer. Elsewhere it is L itself."""
    rho = 1.0
    for p in (0.3, 0.9, 1.4, 1.5707):
        r = 2.0 * rho * math.sin(p) * (1.0 - 1e-4)  # a hair inside D
        assert in_region(r, p, rho)
        assert path_length_as(r, p, rho, False) == pytest.approx(2.0 * rho * p, abs=2e-3)
        assert path_length_as(r, p, rho, True) == pytest.approx(path_length(r, p, rho))
    rng = np.random.default_rng(3)
    r, phi = rng.uniform(0.01, 5.0, 500), rng.uniform(-math.pi, math.pi, 500)
    geo = in_region(r, phi, rho)
    assert np.allclose(path_length_as(r, phi, rho, geo), path_length(r, phi, rho))


@given(st.floats(1e-3, 100.0), st.floats(0.1, 5.0))
def test_the_closed_form_behind_is_the_length_at_pi(r: float, rho: float) -> None:
    assert length_behind(r, rho) == pytest.approx(path_length(r, math.pi, rho), abs=1e-12)


def test_a_large_batch_prices_each_branch_as_one_uav_does() -> None:
    """From SUBSET_MIN elements the CC branch is evaluated on its own elements only."""
    rng = np.random.default_rng(8)
    n = 4 * SUBSET_MIN
    r, phi, rho = rng.uniform(0.0, 6.0, n), rng.uniform(-math.pi, math.pi, n), rng.uniform(0.3, 2.0, n)
    inside = rng.random(n) < 0.3
    vec = path_length_as(r, phi, rho, inside)
    one = [path_length_as(float(r[i]), float(phi[i]), float(rho[i]), bool(inside[i])) for i in range(n)]
    assert inside.any() and (~inside).any()
    assert np.allclose(vec, one, rtol=0.0, atol=1e-12)


def test_a_few_uavs_take_the_scalar_path_one_by_one_with_the_same_figures() -> None:
    """Up to PER_ELEMENT_MAX elements the array call loops the scalar path; above, numpy."""
    from companion.core.dubins import PER_ELEMENT_MAX

    rng = np.random.default_rng(11)
    for n in (1, 3, PER_ELEMENT_MAX, PER_ELEMENT_MAX + 1):
        r, phi = rng.uniform(0.05, 8.0, n), rng.uniform(-math.pi, math.pi, n)
        length = r + rng.uniform(0.0, 6.0, n)
        got_l, got_p = path_length(r, phi, 1.3), bearing_for_length(r, length, 1.3, np.full(n, 0.4))
        assert got_l.shape == got_p.shape == (n,)
        for i in range(n):
            assert got_l[i] == pytest.approx(path_length(float(r[i]), float(phi[i]), 1.3), abs=1e-12)
            assert got_p[i] == pytest.approx(bearing_for_length(float(r[i]), float(length[i]), 1.3, 0.4), abs=1e-7)
