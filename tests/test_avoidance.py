"""The barrier filter (companion.core.cbf): encounters flown closed loop, then whole crossing missions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import load, with_overrides
from companion.core import cbf
from companion.core.metrics import close_pairs

R_C = 0.5  # disk radius: two UAVs are apart while more than 2 R_C = 1 m apart


def fly(
    start,
    goal,
    v,
    wbar,
    t_s=25.0,
    dt=0.01,
    known=None,
    cfg: cbf.CbfConfig | None = None,
    lag_s=0.0,
    memory=True,
    yielding=None,
    track=None,
    said_turns=True,
    said_slack=True,
):
    """Unicycles steering to their goals through the filter; ``known(k, x, y, vx, vy)`` may
    replace what each sees of the others (x, y, vx, vy, age arrays, (N, N)). ``lag_s``: the yaw
    rate follows the command through a first-order lag (0: at once); ``memory``: the filter's
    drop-back state is kept from tick to tick (False: none given); ``yielding`` (N,): those with
    time to lose (the filter's argument); ``track``: a list each step's positions (N, 2) are
    appended to; ``said_turns``: each sees the others' yaw rates (False: assumes them straight
    on); ``said_slack``: each hears who of the others has time to lose (False: the right of way
    by geometry alone). Returns the minimum separation, which arrived and the final positions."""
    cfg = cfg or cbf.CbfConfig()
    start = np.asarray(start, float)
    x, y, th = start[:, 0].copy(), start[:, 1].copy(), start[:, 2].copy()
    goal = np.asarray(goal, float)
    n = len(x)
    v, wbar = np.full(n, v, float) if np.isscalar(v) else np.asarray(v, float), np.full(n, wbar, float)
    iu, ju = np.triu_indices(n, 1)
    idx, valid = cbf.slots(n, iu, ju)
    min_sep = math.inf
    done = np.zeros(n, bool)
    rate, drop = np.zeros(n), cbf.DropBack.none(n) if memory else None
    for k in range(int(t_s / dt)):
        aim = np.arctan2(goal[:, 1] - y, goal[:, 0] - x)
        err = (aim - th + math.pi) % (2 * math.pi) - math.pi
        nominal = np.clip(3.0 * err, -wbar, wbar)
        vx, vy = np.where(done, 0.0, v * np.cos(th)), np.where(done, 0.0, v * np.sin(th))
        ox, oy, ovx, ovy, age = x[idx], y[idx], vx[idx], vy[idx], np.zeros(idx.shape)
        if known is not None:
            ox, oy, ovx, ovy, age = known(k, x, y, vx, vy, idx)
        yields = None if yielding is None else np.asarray(yielding, bool) & ~done
        omega, _, _, new = cbf.filter_rate(  # an arrived UAV hovers at its target: an obstacle
            nominal,
            x,
            y,
            th,
            v,
            wbar,
            ox,
            oy,
            ovx,
            ovy,
            valid,
            ~done[idx],
            age,
            R_C,
            cfg,
            None,
            drop,
            idx,
            dt,
            yields,
            rate[idx] if said_turns else None,
            None,
            yields[idx] & valid if yields is not None and said_slack else None,
        )
        drop = new if memory else None
        omega = np.where(done, 0.0, omega)
        rate = omega if lag_s == 0.0 else rate + (omega - rate) * (1.0 - math.exp(-dt / lag_s))
        th = th + rate * dt
        step = np.where(done, 0.0, v * dt)
        x, y = x + step * np.cos(th), y + step * np.sin(th)
        done |= np.hypot(goal[:, 0] - x, goal[:, 1] - y) < 0.1
        d = np.hypot(x[iu] - x[ju], y[iu] - y[ju])
        min_sep = min(min_sep, float(d.min()))
        if track is not None:
            track.append(np.stack([x, y], axis=1))
        if done.all():
            break
    return min_sep, done, np.stack([x, y], axis=1)


def test_head_on_both_turn_right_and_pass() -> None:
    sep, done, _ = fly([(-6, 0, 0), (6, 0, math.pi)], [(6, 0), (-6, 0)], 1.0, 1.5)
    assert done.all() and sep >= 2 * R_C - 0.05, sep
    # exactly head-on the barrier gives no direction: the tie rule must pick one (right, clockwise)
    a, b, _ = cbf.constraints(
        np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([1.0]),
        np.array([[3.0]]), np.array([[0.0]]), np.array([[-1.0]]), np.array([[0.0]]),
        np.array([[1.1]]), np.array([[True]]), cbf.CbfConfig(),
    )  # fmt: skip
    assert a[0, 0] < 0 and b[0, 0] > 0  # omega <= b / a < 0: turn right


def test_symmetric_four_way_crossing_does_not_deadlock() -> None:
    starts = [(-6, 0, 0), (0, -6, math.pi / 2), (6, 0, math.pi), (0, 6, -math.pi / 2)]
    goals = [(6, 0), (0, 6), (-6, 0), (0, -6)]
    sep, done, _ = fly(starts, goals, 1.0, 1.5, t_s=40.0)
    assert done.all() and sep >= 2 * R_C - 0.05, sep


@pytest.mark.parametrize("lag_s", [0.2, 0.3])
def test_four_way_off_centre_on_a_lagged_turn_the_squeezed_turn_right_a_roundabout(lag_s: float) -> None:
    """Four UAVs 10 m out, two paths 0.5 m off the centre, through a rate lag. From about 3 m
    apart each is squeezed between its two perpendicular neighbours (one asks for a turn left, the
    other right): turning each the way that violated its constraints least turned two of them into
    each other (0.61 m at 0.2 s, 0.23 m at 0.3 s); all four turning right keep 2 r_c + margin."""
    starts = [(-10, 0, 0), (0, -10, math.pi / 2), (10, 0.5, math.pi), (0.5, 10, -math.pi / 2)]
    goals = [(10, 0), (0, 10), (-10, 0.5), (0.5, -10)]
    sep, done, _ = fly(starts, goals, 1.0, 1.0, t_s=60.0, lag_s=lag_s)
    assert done.all() and sep >= 2 * R_C + 0.05, sep


def test_infeasible_squeezed_turns_right_short_of_rate_turns_the_asked_way() -> None:
    """Nothing due within ``due_s``: the roundabout (squeezed: right) or the least violation."""
    wbar = np.array([1.0, 1.0])
    # row 0: one neighbour needs omega >= 0.5, another omega <= -0.2 (a > 0 slot violated least by left)
    # row 1: one neighbour needs omega >= 1.4: only the rate limit is short
    a = np.array([[4.0, -1.0], [2.0, 0.0]])
    b = np.array([[2.0, 0.2], [2.8, -np.inf]])
    for urgency in (None, np.array([[1.0, 1.2], [0.8, np.inf]])):
        omega, infeasible = cbf.solve(np.zeros(2), a, b, wbar, urgency, due_s=0.5)
        assert infeasible.tolist() == [True, True]
        assert omega.tolist() == [-1.0, 1.0]


def test_infeasible_a_constraint_due_within_due_s_comes_first() -> None:
    """Something due within ``due_s``, or leading the next by that: the constraints are met most
    urgent first, each narrowing the interval, the rate the end nearest the first one that would
    empty it."""
    # rows 0, 1: one neighbour needs omega >= 0.5, another omega <= -0.2; the one due first is met
    # and the rate is as close to the other as that allows (the roundabout would turn row 0 right).
    # Row 2: a wall (-inf) before a neighbour. Rows 3, 4 (the flicker of crossing6 seed 12): a
    # neighbour due in 0.2 s asks for more than the rate limit; a far one, satisfied straight on
    # (omega <= 0.33), is in the set or out of it: the turn is the same, left at full rate (the
    # roundabout turned it right whenever the far one was in: full left and full right by turns).
    # Row 5 (crossing6 seed 13): neither due yet, but the first leads the other by more than
    # due_s: it is met first (the roundabout turned the UAV against it until it was due, too late)
    a = np.array([[4.0, -1.0], [4.0, -1.0], [4.0, -1.0], [1.0, -3.0], [1.0, 0.0], [4.0, -1.0]])
    b = np.array([[2.0, 0.2], [2.0, 0.2], [2.0, 0.2], [2.6, -1.0], [2.6, -np.inf], [2.0, 0.2]])
    urgency = np.array([[0.4, 1.0], [1.0, 0.4], [0.1, -np.inf], [0.2, 1.9], [0.2, np.inf], [1.2, 2.0]])
    omega, infeasible = cbf.solve(np.zeros(6), a, b, np.ones(6), urgency, due_s=0.5)
    assert infeasible.all()
    assert omega.tolist() == [0.5, -0.2, -0.2, 1.0, 1.0, 0.5]
    # urgency: seconds to the safety disc flying straight; not closing, never
    t = cbf.urgency(np.array([[3.0, 3.0]]), np.zeros((1, 2)), np.array([[-2.0, 1.0]]), np.zeros((1, 2)), 1.0)
    assert t[0, 0] == pytest.approx(1.0) and t[0, 1] == np.inf


def test_a_uav_with_time_to_lose_swerves_wide_and_the_other_flies_on() -> None:
    """A right-angle crossing: with neither yielding the give-way one (the other on its right) is
    turned 6 m off its line and the other 5 m; with the first one yielding (it has time to
    lose) the other keeps to its line within 0.3 m and both arrive."""
    starts, goals = [(-6, 0.3, 0), (0, -6, math.pi / 2)], [(6, 0.3), (0, 6)]
    off = []
    for yielding in (None, [True, False]):
        track = []
        sep, done, _ = fly(starts, goals, 1.0, 1.5, t_s=60.0, yielding=yielding, track=track)
        assert done.all() and sep >= 2 * R_C, sep
        off.append(float(np.abs(np.asarray(track)[:, 1, 0]).max()))  # UAV 1's cross-track, off x = 0
    assert off[1] < 0.3 and off[0] > 3 * off[1], off


def test_the_one_with_no_time_to_lose_stands_on_whatever_the_geometry() -> None:
    """Right of way by slack first: of a pair where one has time to lose and the other none, the
    one with none stands on (keeps 2 r_c only) and the other gives way, crossing, abreast or
    overtaking; where both or neither have, the geometry decides. Closed loop, a right-angle
    crossing with the northbound UAV yielding: the eastbound one, hearing it, keeps to its line
    (within 0.1 m); by the wider berth alone it is pushed several times further."""
    heading = np.zeros((2, 1))
    px, py = np.array([[0.0], [0.0]]), np.array([[1.0], [-1.0]])  # abreast: from the southern, the northern
    coop = np.ones((2, 1), bool)
    geometry = cbf.stands_on(px, py, heading, heading, coop)
    assert geometry[:, 0].tolist() == [True, False]
    no_one, both = np.zeros(2, bool), np.ones(2, bool)
    for yi, yj in ((no_one, no_one), (both, both)):  # the same slack: the geometry
        assert cbf.stands_on(px, py, heading, heading, coop, None, yi, yj[:, None]).tolist() == geometry.tolist()
    south_yields = np.array([True, False])  # the southern one has time to lose: the northern stands on
    on = cbf.stands_on(px, py, heading, heading, coop, None, south_yields, ~south_yields[:, None])
    assert on[:, 0].tolist() == [False, True]
    crossing = cbf.stands_on(
        np.array([[2.0]]), np.array([[2.0]]), np.array([[0.0]]), np.array([[math.pi / 2]]), np.ones((1, 1), bool),
        None, np.array([False]), np.array([[True]]),
    )  # fmt: skip
    assert crossing[0, 0]  # crossing, where both would give way: the one with no time to lose stands on
    obstacle = cbf.stands_on(
        np.array([[2.0]]), np.array([[2.0]]), np.array([[0.0]]), np.array([[math.pi / 2]]), np.zeros((1, 1), bool),
        None, np.array([False]), np.array([[True]]),
    )  # fmt: skip
    assert not obstacle[0, 0]  # an obstacle is always given way to
    starts, goals = [(-6, 0.3, 0), (0, -6, math.pi / 2)], [(6, 0.3), (0, 6)]
    off = []
    for said in (True, False):
        track = []
        sep, done, _ = fly(starts, goals, 1.0, 1.5, t_s=60.0, yielding=[False, True], track=track, said_slack=said)
        assert done.all() and sep >= 2 * R_C, sep
        off.append(float(np.abs(np.asarray(track)[:, 0, 1] - 0.3).max()))  # the eastbound one, off y = 0.3
    assert off[0] < 0.1 and off[1] > 2 * off[0], off


def test_eight_in_a_circle_to_the_antipodes() -> None:
    ang = 2 * math.pi * np.arange(8) / 8
    starts = [(7 * math.cos(a), 7 * math.sin(a), a + math.pi) for a in ang]
    goals = [(-7 * math.cos(a), -7 * math.sin(a)) for a in ang]
    sep, done, _ = fly(starts, goals, 1.0, 1.5, t_s=60.0)
    assert done.all() and sep >= 2 * R_C - 0.05, sep


def test_the_overtaker_gives_way_and_the_overtaken_stands_on() -> None:
    # stands on (keeps 2 r_c only): the one ahead (same way), not the one behind; neither when
    # crossing; nor a neighbour that does not take part (an obstacle: we always give way)
    s = cbf.stands_on(
        np.array([[2.0], [-2.0]]), np.array([[0.0], [0.0]]), np.array([[0.0], [0.0]]),
        np.array([[0.0], [0.0]]), np.array([[True], [True]]),
    )  # fmt: skip
    assert s[:, 0].tolist() == [False, True]
    crossing = cbf.stands_on(
        np.array([[2.0]]), np.array([[2.0]]), np.array([[0.0]]), np.array([[math.pi]]), np.array([[True]])
    )
    assert not crossing[0, 0]
    obstacle = cbf.stands_on(
        np.array([[-2.0]]), np.array([[0.0]]), np.array([[0.0]]), np.array([[0.0]]), np.array([[False]])
    )
    assert not obstacle[0, 0]
    # abreast, the other a hair behind: not overtaking, so the abreast rule decides: the one
    # with the other on its left (the first, the other 0.83 m north of it) stands on
    abreast = cbf.stands_on(
        np.array([[0.011], [-0.011]]), np.array([[0.833], [-0.833]]), np.array([[0.054], [-0.0008]]),
        np.array([[-0.0008], [0.054]]), np.array([[True], [True]]),
    )  # fmt: skip
    assert abreast[:, 0].tolist() == [True, False]
    sep, done, pos = fly([(-6, 0, 0), (-3, 0, 0)], [(8, 0), (4, 0)], [1.0, 0.4], 1.5, t_s=30.0)
    assert done.all() and sep >= 2 * R_C - 0.05, sep


def test_abreast_each_turning_towards_a_target_beyond_the_other_keeps_apart_and_arrives() -> None:
    """Side by side the pair is at its closest now (t* = 0); the turn must still count (it closed to
    0.83 m when it did not). Held off each other with equal barriers the two flew on in parallel
    for ever (issue 13's abreast deadlock): now the one with the other on its right gives way (keeps
    2 r_c + margin) and the other stands on, closing to no less than 2 r_c, so the give-way one
    is pushed aside and they cross."""
    for gap in (1.2, 1.5):
        sep, done, _ = fly([(0, gap / 2, 0), (0, -gap / 2, 0)], [(12, -3), (12, 3)], 1.0, 1.0, t_s=40)
        assert sep >= 2 * R_C, (gap, sep)
        assert done.all(), gap


@pytest.mark.parametrize("lag_s", [0.1, 0.2, 0.3])
def test_abreast_on_a_lagged_turn_the_give_way_drops_back_and_crosses_behind(lag_s: float) -> None:
    """Through a response lag the stand-on UAV's push no longer moves the give-way one aside: the
    pair flew on abreast (``sim3_crossing`` at 0.2 s: 17 s side by side, then out of the arena).
    With the filter's drop-back state kept from tick to tick, the give-way turns away, falls in
    behind and crosses the other's wake: both arrive and the pair never comes closer than 2 r_c."""
    for gap in (1.2, 1.5):
        sep, done, _ = fly([(0, gap / 2, 0), (0, -gap / 2, 0)], [(12, -3), (12, 3)], 1.0, 1.0, t_s=40, lag_s=lag_s)
        assert done.all(), (lag_s, gap)
        assert sep >= 2 * R_C, (lag_s, gap, sep)
    # the scenario is the deadlock: without the memory (and the turns said), at 0.1 s the give-way
    # one is held abreast past its target (the stand-on one, which keeps only 2 r_c, gets by)
    _, done, pos = fly(
        [(0, 0.75, 0), (0, -0.75, 0)], [(12, -3), (12, 3)], 1.0, 1.0, t_s=40, lag_s=0.1, memory=False, said_turns=False
    )
    assert not done.all() and (pos[~done, 0] > 13.0).all(), pos


def test_the_drop_back_lasts_until_it_is_behind_the_ones_it_turns_from() -> None:
    """A UAV dropping back (turning left, away from its partner on its right) keeps turning until
    it is a safety distance behind the partner (within reach, however far: crossing20 seed 22,
    released at ``drop_back_m`` it wove beside the partner), and behind a near one on the side it
    turns from; not for a near one on the side it turns to (crossing20 seed 1: it turned into that
    one and flew straight for 12 s)."""
    cfg = cbf.CbfConfig()
    one = lambda *z: np.array([z], float)  # noqa: E731 - a (1, 2) neighbour array

    def kept(partner, other, partner_in_reach=True) -> bool:
        """Slot 0: the partner (id 7), slot 1 another (id 3), each (x, y) [m]; all head east."""
        (px0, py0), (px1, py1) = partner, other
        state = cbf.DropBack(np.array([1.0]), np.array([7]), np.zeros(1))
        b = one(-1.0 if partner_in_reach else -np.inf, -1.0)
        _, new = cbf.drop_back(
            state, np.array([[7, 3]]), np.zeros(1), one(1.0, 1.0), b, one(px0, px1), one(py0, py1),
            np.zeros((1, 2)), np.ones((1, 2), bool), one(py0 > 0, py1 > 0).astype(bool),
            np.ones((1, 2), bool), np.ones(1), cfg, 0.02, np.full((1, 2), 2 * R_C + cfg.margin_m),
        )  # fmt: skip
        return bool(new.sign[0] == 1.0)

    far = (30.0, 30.0)  # well ahead of it: this UAV is in its stern sector
    assert cfg.drop_back_m < 1.8
    assert kept((0.2, -1.8), far)  # the partner abreast 1.8 m to the right: still beside it
    assert kept((0.8, -1.8), far)  # 0.8 m ahead (in its stern sector): turning in would cut its disc
    assert not kept((2.0, -1.8), far)  # the partner 2 m ahead: this UAV is behind it
    assert not kept((0.2, -1.8), far, partner_in_reach=False)  # the partner out of the pair test's reach
    assert kept(far, (0.2, -1.2))  # a near one on the right (the side it turns from), abreast
    assert not kept(far, (0.2, 1.2))  # a near one on the left (the side it turns to)


def test_abreast_the_one_with_the_other_on_its_right_gives_way() -> None:
    """Heading east side by side: the southern UAV has the northern one on its left and stands on."""
    px, py = np.array([[0.0], [0.0]]), np.array([[1.0], [-1.0]])  # from the southern, from the northern
    heading = np.zeros((2, 1))
    on = cbf.stands_on(px, py, heading, heading, np.ones((2, 1), bool))
    assert on[:, 0].tolist() == [True, False]
    ahead = cbf.stands_on(np.array([[2.0]]), np.array([[0.3]]), heading[:1], heading[:1], np.ones((1, 1), bool))
    assert not ahead[0, 0]  # the other ahead: overtaking, not abreast


def test_a_neighbour_known_only_by_a_stale_prediction_is_kept_clear_of() -> None:
    """UAV 2's state stops arriving 2 s in; UAV 1 keeps clear of its last state carried forward
    (constant velocity), with the margin widened by the age, and takes the whole share."""
    frozen = {}

    def known(k, x, y, vx, vy, idx):
        t = k * 0.01
        ox, oy, ovx, ovy = x[idx].copy(), y[idx].copy(), vx[idx].copy(), vy[idx].copy()
        age = np.zeros(idx.shape)
        if t >= 2.0:
            if not frozen:
                frozen.update(x=x[1], y=y[1], vx=vx[1], vy=vy[1], t=t)
            dt = t - frozen["t"]
            ox[0, 0], oy[0, 0] = frozen["x"] + frozen["vx"] * dt, frozen["y"] + frozen["vy"] * dt
            ovx[0, 0], ovy[0, 0], age[0, 0] = frozen["vx"], frozen["vy"], dt
        return ox, oy, ovx, ovy, age

    sep, done, _ = fly([(-6, 0.3, 0), (6, -0.3, math.pi)], [(6, 0.3), (-6, -0.3)], 1.0, 1.5, known=known)
    assert done[0] and sep >= 2 * R_C - 0.05, sep
    # the widened margin: an old prediction is kept further away
    args = [np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([1.0])]
    nb = [np.array([[3.0]]), np.array([[0.5]]), np.array([[-1.0]]), np.array([[0.0]])]

    def swerve(age: float) -> float:
        w, active, _, _ = cbf.filter_rate(
            np.array([0.0]), *args, np.array([1.5]), *nb, np.array([[True]]), np.array([[True]]),
            np.array([[age]]), R_C,
        )  # fmt: skip
        return abs(float(w[0]))

    assert swerve(2.0) > swerve(0.0) > 0.0


def test_close_pairs_agrees_with_the_distance_matrix() -> None:
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 30, 400), rng.uniform(0, 30, 400)
    i, j, d = close_pairs(x, y, 1.5)
    full = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    iu, ju = np.nonzero(np.triu(full < 1.5, 1))
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == sorted(zip(iu.tolist(), ju.tolist(), strict=True))
    assert np.allclose(np.sort(d), np.sort(full[iu, ju]))


def test_holding_overlaps_are_the_pairs_whose_circles_and_berth_meet() -> None:
    """Each pair's need is its own: both circles' radii and the berth; brute force agrees."""
    from companion.core.metrics import holding_overlaps

    i, j, d, need = holding_overlaps(np.array([0.0, 4.0, 10.0]), np.zeros(3), np.array([1.5, 2.0, 1.0]), 1.1)
    assert (i.tolist(), j.tolist()) == ([0], [1]) and d[0] == 4.0 and need[0] == pytest.approx(4.6)
    rng = np.random.default_rng(5)
    x, y, hold = rng.uniform(0, 40, 300), rng.uniform(0, 40, 300), rng.uniform(0.5, 2.5, 300)
    i, j, d, need = holding_overlaps(x, y, hold, 1.1)
    full = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    iu, ju = np.nonzero(np.triu(full < hold[:, None] + hold[None, :] + 1.1, 1))
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == sorted(zip(iu.tolist(), ju.tolist(), strict=True))
    assert len(iu) > 0 and np.all(d < need)
    assert holding_overlaps(np.zeros(1), np.zeros(1), np.ones(1), 1.1)[0].size == 0


@pytest.mark.parametrize("n", [40, 400])
def test_separation_misses_no_close_pair_between_its_searches(n: int) -> None:
    """The Verlet list searches only when someone moved half a safe distance; every step it must
    still see what the full distance matrix sees: the minimum and each pair's closest approach."""
    from sitl.kinematic import Separation

    rng = np.random.default_rng(n)
    x, y = rng.uniform(0, 12 * math.sqrt(n / 40), n), rng.uniform(0, 12 * math.sqrt(n / 40), n)
    vx, vy = rng.normal(0, 3, n), rng.normal(0, 3, n)
    sep, best, low = Separation(0.6), {}, math.inf
    for step in range(400):
        x, y = x + vx * 1e-3, y + vy * 1e-3
        sep.update(step * 1e-3, x, y)
        full = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
        iu, ju = np.triu_indices(n, 1)
        low = min(low, float(full[iu, ju].min()))
        for a, b in zip(*np.nonzero(np.triu(full < 0.6, 1)), strict=True):
            best[(int(a), int(b))] = min(best.get((int(a), int(b)), math.inf), float(full[a, b]))
    s = sep.summary(n)
    assert s["pairs_closer_than_2rc"] == len(best) > 0
    assert s["min_separation_m"] == pytest.approx(low, abs=1e-12)
    for p in s["close_pairs"]:
        assert p["d_m"] == pytest.approx(best[(p["i"], p["j"])], abs=1e-12)


@pytest.mark.parametrize("name", ["crossing6", "crossing10", "crossing20"])
def test_crossing_missions_keep_apart_and_arrive_together(name: str) -> None:
    """The shipped crossing missions (targets 6.1 m apart: room for two holding circles) with the
    filter: all arrive together, no pair under 2 r_c; without it the traffic comes closer."""
    from pathlib import Path

    from sitl.kinematic import run

    root = Path(__file__).resolve().parents[1]
    cfg = load(root / "mission_configs" / f"{name}.toml")
    s = run(cfg, record=False).summary
    assert s["arrived"] == cfg.n and s["pairs_closer_than_2rc"] == 0, s["close_pairs"][:3]
    assert s["min_separation_m"] >= 2 * cfg.avoidance.disk_radius_m
    assert s["spread_s"] <= 0.10 and s["ratio"] <= 1.5, (s["spread_s"], s["ratio"])
    off = run(with_overrides(cfg, avoidance={"enabled": False}), record=False).summary
    assert off["min_separation_m"] < s["min_separation_m"]  # the traffic is real: without it they come closer


def test_arrivals_at_the_deadline_are_no_conflict() -> None:
    """Two UAVs 0.4 s from targets 3.6 m apart, on lines that cross 1.5 s past them. The team
    stops at the deadline: cut there, the look-ahead sees no conflict and leaves the law alone;
    with the whole 2 s range it swerves one off its final approach (SITL: a missed 5 cm disc)."""
    cfg = cbf.CbfConfig()
    v = 1.0
    # UAV 0 at (0, 0) flying +x, target (0.4, 0); UAV 1 flying -y, target (2.0, 1.5), now at (2.0, 1.9)
    args = (
        np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([v]), np.array([1.36]),
        np.array([[2.0]]), np.array([[1.9]]), np.array([[0.0]]), np.array([[-v]]),
        np.array([[True]]), np.array([[True]]), np.array([[0.0]]), R_C, cfg,
    )  # fmt: skip
    _, active_whole, _, _ = cbf.filter_rate(*args)
    assert bool(active_whole[0])  # the straight lines meet near (2, 0) within 2 s: a conflict
    _, active_cut, _, _ = cbf.filter_rate(*args, cbf.horizon(np.array([0.4]), cfg))
    assert not bool(active_cut[0])
    # past the deadline (late: a second lap) the whole range is back
    assert cbf.horizon(np.array([-0.2]), cfg)[0] == cfg.range_s
    assert cbf.horizon(np.array([5.0]), cfg)[0] == cfg.range_s


def test_the_neighbours_said_turn_counts_and_abreast_only_where_it_tightens() -> None:
    """A neighbour's turn rate moves its closest approach: turning towards our line tightens the
    pair's constraint (b rises), turning away relaxes it. Abreast, only the tightening part counts:
    the give-way's turn away is its drop-back, which ends, and the stand-on must not count on it."""

    def b_of(other: tuple[float, float, float], turn: float) -> float:
        ox, oy, heading = other
        one = lambda z: np.array([[z]])  # noqa: E731 - a (1, 1) neighbour array
        px, py, hj = one(ox), one(oy), one(heading)
        _, _, abreast, _ = cbf._encounter(px, py, np.zeros((1, 1)), hj)
        _, b, _ = cbf.constraints(
            np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1), px, py, np.cos(hj), np.sin(hj),
            one(2 * R_C + 0.1), np.ones((1, 1), bool), cbf.CbfConfig(), None, one(turn), abreast,
        )  # fmt: skip
        return float(b[0, 0])

    crossing = (3.0, 0.8, math.pi)  # 3 m ahead, 0.8 m to the left, coming the other way
    assert b_of(crossing, 1.0) > b_of(crossing, 0.0) + 0.5 > b_of(crossing, -1.0) + 1.0  # its left: south, at us
    abreast = (0.0, 1.05, 0.0)  # 1.05 m on our left, the same way
    assert b_of(abreast, 1.0) == b_of(abreast, 0.0)  # turning away (north): not counted
    assert b_of(abreast, -1.0) > b_of(abreast, 0.0) + 0.5  # turning towards us: counted


def _by_the_wall(walls, lag_s: float, starts, goals, t_s: float = 10.0) -> tuple[float, float]:
    """UAVs at 1 m/s (wbar 1.5 rad/s) steering at their goals through the filter with ``walls``
    (None: none) and a yaw-rate lag: (the largest x any reached, the pair's closest distance)."""
    v, wbar, dt = 1.0, 1.5, 0.01
    start = np.asarray(starts, float)
    x, y, th = start[:, 0].copy(), start[:, 1].copy(), start[:, 2].copy()
    goal = np.asarray(goals, float)
    n = len(x)
    idx, valid = cbf.slots(n, *np.triu_indices(n, 1))
    rate = np.zeros(n)
    far, closest = -math.inf, math.inf
    for _ in range(int(t_s / dt)):
        aim = np.arctan2(goal[:, 1] - y, goal[:, 0] - x)
        nominal = np.clip(3.0 * ((aim - th + math.pi) % (2 * math.pi) - math.pi), -wbar, wbar)
        vx, vy = v * np.cos(th), v * np.sin(th)
        omega, _, _, _ = cbf.filter_rate(
            nominal, x, y, th, np.full(n, v), np.full(n, wbar), x[idx], y[idx], vx[idx], vy[idx], valid,
            np.ones(idx.shape, bool), np.zeros(idx.shape), R_C, cbf.CbfConfig(), walls_m=walls,
        )  # fmt: skip
        rate = rate + (omega - rate) * (dt / lag_s if lag_s > 0 else 1.0)
        th = th + rate * dt
        x, y = x + v * np.cos(th) * dt, y + v * np.sin(th) * dt
        far = max(far, float(x.max()))
        if n > 1:
            closest = min(closest, float(np.hypot(x[0] - x[1], y[0] - y[1])))
    return far, closest


def test_the_arenas_walls_are_kept_clear_like_neighbours() -> None:
    """Each wall (here x = 5) is the UAV's mirror image, a neighbour flying its reflected
    velocity: the filter keeps half the safety distance from it, through a 0.2 s lag. A UAV
    steering at a goal beyond the wall stops short of it (without the walls it leaves). Two
    meeting head-on along the wall, 0.7 m inside it, are squeezed between the wall and each
    other: the wall comes first, they turn away from it and still pass 2 r_c apart (the
    roundabout's turn right took one out to x = 6.1 m)."""
    walls = (-10.0, 5.0, -10.0, 10.0)
    alone = ([[1.0, 0.0, 0.0]], [[9.0, 0.0]])
    head_on = ([[4.0, -4.0, 0.5 * math.pi], [3.6, 5.0, -0.5 * math.pi]], [[4.0, 9.0], [3.6, -9.0]])
    assert _by_the_wall(None, 0.2, *alone)[0] > 5.0  # the premise: without the walls it leaves
    for lag_s in (0.0, 0.2):
        assert _by_the_wall(walls, lag_s, *alone)[0] < 5.0 - R_C, lag_s
        far, closest = _by_the_wall(walls, lag_s, *head_on)
        assert far < 5.0 - 0.5 * R_C and closest >= 2 * R_C, (lag_s, far, closest)
