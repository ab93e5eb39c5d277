"""Tests of the link impairment model (teleop.link): profiles, jitter, loss, queue, changes.

The model takes typed configurations only; the KEY=VALUE text form is tested in
test_link_settings.py.

Distribution checks use a two-sided Kolmogorov–Smirnov statistic against analytic CDFs written
here from the textbook definitions, with the asymptotic 1 % critical value 1.63 / sqrt(n).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from teleop.errors import ConfigError
from teleop.link import (
    BernoulliLoss,
    ChangeRecord,
    ConstantDelay,
    Delivery,
    Drop,
    GilbertElliottLoss,
    LinkConfig,
    LinkModel,
    LognormalJitter,
    NoJitter,
    NoLoss,
    NormalJitter,
    ParetoJitter,
    RampDelay,
    SinusoidDelay,
    StepsDelay,
    TraceDelay,
    UniformJitter,
)

KS_CRITICAL_1PCT = 1.63


def phi(z: float) -> float:
    """Standard normal CDF."""
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def ks_statistic(samples: np.ndarray, cdf) -> float:
    """Two-sided KS statistic sup |F_n(x) − F(x)|."""
    x = np.sort(np.asarray(samples, dtype=float))
    n = x.size
    f = np.array([cdf(v) for v in x])
    i = np.arange(1, n + 1)
    return float(max(np.max(i / n - f), np.max(f - (i - 1) / n)))


def run(model: LinkModel, n: int, dt_s: float = 0.001, t0_s: float = 0.0) -> list:
    """Submit n messages at a fixed period; return all submit records flattened."""
    out = []
    for i in range(n):
        out.extend(model.submit(("p", i), t0_s + i * dt_s, i))
    return out


def originals(records) -> list[Delivery]:
    return [r for r in records if r.fate == "delivered"]


# -- profiles ----------------------------------------------------------------------------------


def test_constant_profile():
    p = ConstantDelay(0.25)
    assert [p.delay_at(t) for t in (-5.0, 0.0, 1e6)] == [0.25, 0.25, 0.25]


def test_steps_profile_is_piecewise_constant_and_held_before_first():
    p = StepsDelay(((1.0, 0.1), (5.0, 0.5), (10.0, 0.2)))
    assert p.delay_at(0.0) == 0.1  # before the first step: the first delay
    assert p.delay_at(1.0) == 0.1
    assert p.delay_at(4.999) == 0.1
    assert p.delay_at(5.0) == 0.5  # a step applies at its own time
    assert p.delay_at(9.0) == 0.5
    assert p.delay_at(10.0) == 0.2
    assert p.delay_at(1e9) == 0.2


def test_ramp_profile_holds_before_and_after():
    p = RampDelay(start_s=2.0, end_s=6.0, from_s=0.1, to_s=0.9)
    assert p.delay_at(0.0) == 0.1
    assert p.delay_at(2.0) == 0.1
    assert p.delay_at(4.0) == pytest.approx(0.5)
    assert p.delay_at(5.0) == pytest.approx(0.7)
    assert p.delay_at(6.0) == 0.9
    assert p.delay_at(100.0) == 0.9


def test_sinusoid_profile_values():
    p = SinusoidDelay(mean_s=0.5, amplitude_s=0.2, period_s=4.0, phase_rad=0.0)
    assert p.delay_at(0.0) == pytest.approx(0.5)
    assert p.delay_at(1.0) == pytest.approx(0.7)
    assert p.delay_at(3.0) == pytest.approx(0.3)
    shifted = SinusoidDelay(0.5, 0.2, 4.0, phase_rad=math.pi / 2)
    assert shifted.delay_at(0.0) == pytest.approx(0.7)
    full = SinusoidDelay(0.3, 0.3, 1.0)
    assert min(full.delay_at(t) for t in np.linspace(0, 2, 2001)) >= 0.0


def test_trace_profile_interpolates_and_holds_ends():
    p = TraceDelay(t_s=[0.0, 1.0, 3.0], delay_s=[0.2, 0.4, 0.0], start_s=10.0)
    assert p.delay_at(0.0) == 0.2  # before the trace: first sample held
    assert p.delay_at(10.0) == 0.2
    assert p.delay_at(10.5) == pytest.approx(0.3)
    assert p.delay_at(12.0) == pytest.approx(0.2)
    assert p.delay_at(13.0) == 0.0
    assert p.delay_at(50.0) == 0.0  # after: last sample held
    assert TraceDelay([0.0], [0.3]).delay_at(-1.0) == 0.3


def _random_profiles(rng: np.random.Generator):
    for _ in range(40):
        t = np.sort(rng.choice(np.arange(-3.0, 9.0, 0.25), size=rng.integers(1, 6), replace=False))
        d = rng.uniform(0.0, 1.0, size=t.size)
        yield StepsDelay(tuple(zip(t.tolist(), d.tolist(), strict=True)))
        yield TraceDelay(t, d, start_s=float(rng.uniform(-2.0, 2.0)))
        a, b = sorted(rng.uniform(-3.0, 9.0, size=2))
        yield RampDelay(a, b + 0.01, *rng.uniform(0.0, 1.0, size=2))
        mean = float(rng.uniform(0.0, 1.0))
        yield SinusoidDelay(mean, mean * float(rng.uniform()), float(rng.uniform(1.0, 20.0)),
                            float(rng.uniform(-7.0, 7.0)))  # fmt: skip
        yield ConstantDelay(float(rng.uniform(0.0, 1.0)))


def test_the_largest_delay_of_an_interval_is_exact():
    """max_delay_s(a, b) is at least every sampled d(t) in [a, b] and is reached: it equals d at
    an end or at a knot/crest inside, so a fine grid comes within its slope times the step."""
    rng = np.random.default_rng(7)
    for p in _random_profiles(rng):
        a, b = sorted(rng.uniform(-4.0, 10.0, size=2))
        ts = np.linspace(a, b, 4001)
        sampled = max(p.delay_at(float(t)) for t in ts)
        exact = p.max_delay_s(a, b)
        assert exact >= sampled - 1e-12, p
        assert exact <= sampled + 1e-3, p  # grid step < 3.6 ms; no crest sharper than 1 s period
    assert StepsDelay(((0.0, 0.1), (5.0, 0.9), (5.001, 0.1))).max_delay_s(0.0, 10.0) == 0.9
    assert SinusoidDelay(0.5, 0.2, 4.0).max_delay_s(1.5, 2.5) == pytest.approx(0.5 + 0.2 * math.sin(
        2 * math.pi * 1.5 / 4.0))  # fmt: skip
    with pytest.raises(ConfigError):
        ConstantDelay(0.1).max_delay_s(1.0, 0.0)


# -- FIFO and reorder --------------------------------------------------------------------------


def test_fifo_never_reorders_under_large_jitter():
    cfg = LinkConfig(profile=ConstantDelay(0.1), jitter=NormalJitter(std_s=0.5), dup_p=0.2)
    m = LinkModel(cfg, seed=3)
    recs = run(m, 3000)
    released = []
    now = 0.0
    while len(m):
        now += 0.013
        released.extend(m.pop_due(now))
    seqs = [d.seq for d in released]
    assert seqs == sorted(seqs)
    # release_i = max(t_i + delay_i, release_{i-1}), exactly, in submission order.
    prev = -math.inf
    for d in recs:
        assert d.release_s == max(d.t_send_s + d.chosen_delay_s, prev)
        prev = d.release_s
    assert any(d.hold_s > 0 for d in recs)  # jitter really did try to reorder
    assert [d.release_s for d in released] == sorted(d.release_s for d in released)


def test_reorder_true_overtakes_and_releases_at_send_plus_delay():
    cfg = LinkConfig(profile=ConstantDelay(0.1), jitter=NormalJitter(std_s=0.05), reorder=True)
    m = LinkModel(cfg, seed=3)
    recs = run(m, 2000)
    for d in recs:
        assert d.release_s == d.t_send_s + d.chosen_delay_s
        assert d.hold_s == 0.0
    released = m.pop_due(math.inf)
    seqs = [d.seq for d in released]
    assert seqs != sorted(seqs)
    assert [d.release_s for d in released] == sorted(d.release_s for d in released)


def test_pop_due_is_stable_and_next_release():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.5)), seed=0)
    assert m.next_release_s() is None
    for i in range(3):
        m.submit(i, 1.0, i)  # same send time: same release
    assert m.next_release_s() == 1.5
    assert m.pop_due(1.4999) == []
    assert [d.seq for d in m.pop_due(1.5)] == [0, 1, 2]
    assert m.next_release_s() is None


def test_submit_rejects_time_going_back_and_nan():
    m = LinkModel(LinkConfig(), seed=0)
    m.submit(None, 1.0, 0)
    with pytest.raises(ValueError):
        m.submit(None, 0.5, 1)
    with pytest.raises(ValueError):
        m.submit(None, math.nan, 1)
    with pytest.raises(ValueError):
        m.pop_due(math.nan)


# -- jitter distributions ----------------------------------------------------------------------

N_DIST = 20000
BASE_S = 1.0


def _lomax_cdf(x: float, scale: float, shape: float) -> float:
    return 0.0 if x < 0 else 1.0 - (1.0 + x / scale) ** (-shape)


@pytest.mark.parametrize(
    ("jitter", "cdf", "mean", "mean_sd"),
    [
        (
            UniformJitter(half_width_s=0.2),
            lambda x: min(1.0, max(0.0, (x - (BASE_S - 0.2)) / 0.4)),
            BASE_S,
            0.4 / math.sqrt(12),
        ),
        (NormalJitter(std_s=0.05), lambda x: phi((x - BASE_S) / 0.05), BASE_S, 0.05),
        (
            LognormalJitter(median_s=0.05, sigma=0.5),
            lambda x: 0.0 if x <= BASE_S else phi(math.log((x - BASE_S) / 0.05) / 0.5),
            BASE_S + 0.05 * math.exp(0.125),
            0.05 * math.sqrt((math.exp(0.25) - 1) * math.exp(0.25)),
        ),
        (
            ParetoJitter(scale_s=0.04, shape=3.0),
            lambda x: _lomax_cdf(x - BASE_S, 0.04, 3.0),
            BASE_S + 0.04 / 2.0,
            0.04 * math.sqrt(3.0 / (4.0 * 1.0)),  # scale·sqrt(α / ((α−1)²(α−2)))
        ),
    ],
    ids=["uniform", "normal", "lognormal", "pareto"],
)
def test_chosen_delay_distribution(jitter, cdf, mean, mean_sd):
    m = LinkModel(LinkConfig(profile=ConstantDelay(BASE_S), jitter=jitter), seed=11)
    delays = np.array([d.chosen_delay_s for d in run(m, N_DIST)])
    assert ks_statistic(delays, cdf) < KS_CRITICAL_1PCT / math.sqrt(N_DIST)
    assert abs(delays.mean() - mean) < 5.0 * mean_sd / math.sqrt(N_DIST)


def test_no_jitter_is_exact():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.3)), seed=1)
    assert {d.chosen_delay_s for d in run(m, 100)} == {0.3}


def test_normal_jitter_larger_than_mean_clamps_at_zero():
    base, std, n = 0.01, 0.05, 20000
    m = LinkModel(LinkConfig(profile=ConstantDelay(base), jitter=NormalJitter(std)), seed=5)
    recs = run(m, n)
    delays = np.array([d.chosen_delay_s for d in recs])
    assert delays.min() == 0.0
    assert all(d.release_s >= d.t_send_s for d in recs)  # never released before it was sent
    p0 = phi(-base / std)  # P(base + J <= 0)
    assert abs(np.mean(delays == 0.0) - p0) < 4.0 * math.sqrt(p0 * (1 - p0) / n)
    # Above 0 the distribution is the unclamped normal's, conditioned on being positive (the KS
    # formula assumes a continuous CDF, so the atom at 0 is left out).
    pos = delays[delays > 0.0]
    cdf = lambda x: (phi((x - base) / std) - p0) / (1.0 - p0)  # noqa: E731
    assert ks_statistic(pos, cdf) < KS_CRITICAL_1PCT / math.sqrt(pos.size)


# -- loss and duplication ----------------------------------------------------------------------


def test_bernoulli_loss_rate():
    p, n = 0.1, 20000
    m = LinkModel(LinkConfig(loss=BernoulliLoss(p)), seed=2)
    recs = run(m, n)
    lost = sum(isinstance(r, Drop) for r in recs)
    assert abs(lost - p * n) < 4.0 * math.sqrt(n * p * (1 - p))
    assert m.counters().dropped == lost


def _loss_sequence(loss, n: int, seed: int) -> np.ndarray:
    m = LinkModel(LinkConfig(loss=loss), seed=seed)
    return np.array([isinstance(r, Drop) for r in run(m, n)])


def test_gilbert_elliott_stationary_rate_and_burst_length():
    p_gb, p_bg, n = 0.05, 0.25, 50000
    lost = _loss_sequence(GilbertElliottLoss(p_gb, p_bg), n, seed=4)
    pi_bad = p_gb / (p_gb + p_bg)  # stationary P(Bad) of the two-state chain
    assert abs(lost.mean() - pi_bad) < 0.02
    # Bursts: maximal runs of consecutive losses; geometric with mean 1 / p_bad_to_good.
    edges = np.diff(np.concatenate(([0], lost.astype(int), [0])))
    bursts = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert abs(bursts.mean() - 1.0 / p_bg) < 0.4


def test_gilbert_elliott_partial_loss_in_states():
    loss = GilbertElliottLoss(0.1, 0.3, loss_in_good=0.02, loss_in_bad=0.6)
    lost = _loss_sequence(loss, 50000, seed=8)
    pi_bad = 0.1 / 0.4
    assert abs(lost.mean() - ((1 - pi_bad) * 0.02 + pi_bad * 0.6)) < 0.02


def test_duplication_rate_and_copies():
    p, n = 0.2, 20000
    cfg = LinkConfig(profile=ConstantDelay(0.05), jitter=UniformJitter(0.04), dup_p=p)
    m = LinkModel(cfg, seed=6)
    recs = run(m, n)
    dups = [r for r in recs if r.fate == "duplicate"]
    assert abs(len(dups) - p * n) < 4.0 * math.sqrt(n * p * (1 - p))
    by_seq = {r.seq: r for r in originals(recs)}
    for d in dups:
        orig = by_seq[d.seq]
        assert d.payload is orig.payload and d.t_send_s == orig.t_send_s
        assert d.release_s >= orig.release_s  # FIFO: the copy comes after its original
    assert any(d.jitter_s != by_seq[d.seq].jitter_s for d in dups)  # independent draw
    assert m.counters().duplicated == len(dups)


def test_dropped_messages_are_not_duplicated():
    m = LinkModel(LinkConfig(loss=BernoulliLoss(1.0), dup_p=1.0), seed=0)
    for i in range(20):
        (rec,) = m.submit(i, float(i), i)
        assert isinstance(rec, Drop) and rec.fate == "dropped"
    assert m.counters().duplicated == 0


# -- runtime changes ---------------------------------------------------------------------------


def test_delay_decrease_with_messages_queued_bunches_under_fifo():
    m = LinkModel(LinkConfig(profile=ConstantDelay(1.0)), seed=0)
    before = run(m, 51, dt_s=0.01)  # t = 0 .. 0.5, released at t + 1
    rec = m.change(LinkConfig(profile=ConstantDelay(0.1)), at_s=0.5)
    assert rec == ChangeRecord(
        effective_s=0.5,
        old=LinkConfig(profile=ConstantDelay(1.0)),
        new=LinkConfig(profile=ConstantDelay(0.1)),
    )
    after = [m.submit(i, 0.51 + 0.01 * i, 100 + i)[0] for i in range(150)]
    assert [d.release_s for d in before] == [d.t_send_s + 1.0 for d in before]  # kept
    last_queued = before[-1].release_s
    for d in after:
        assert d.base_delay_s == 0.1
        assert d.release_s == max(d.t_send_s + 0.1, last_queued)  # bunch behind, no overtaking
    assert sum(d.release_s == last_queued for d in after) > 50
    seqs = [d.seq for d in m.pop_due(math.inf)]
    assert seqs == sorted(seqs)


def test_delay_decrease_with_reorder_lets_new_messages_overtake():
    m = LinkModel(LinkConfig(profile=ConstantDelay(1.0), reorder=True), seed=0)
    m.submit("old", 0.0, 0)
    m.change(LinkConfig(profile=ConstantDelay(0.1), reorder=True), at_s=0.2)
    m.submit("new", 0.2, 1)
    assert [d.payload for d in m.pop_due(math.inf)] == ["new", "old"]


def test_delay_increase_keeps_queued_and_delays_later():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.1)), seed=0)
    before = run(m, 10, dt_s=0.01)
    m.change(LinkConfig(profile=ConstantDelay(1.0)), at_s=0.1)
    after = [m.submit(i, 0.1 + 0.01 * i, 10 + i)[0] for i in range(10)]
    assert [d.release_s for d in before] == [d.t_send_s + 0.1 for d in before]
    assert [d.release_s for d in after] == [d.t_send_s + 1.0 for d in after]
    assert [d.seq for d in m.pop_due(0.5)] == list(range(10))  # all old ones, on time
    assert m.pop_due(1.0) == []  # the gap: nothing between the last old and first new release
    assert m.next_release_s() == after[0].release_s


def test_change_takes_effect_at_its_instant():
    before, after = LinkConfig(profile=ConstantDelay(0.2)), LinkConfig(profile=ConstantDelay(0.5))
    m = LinkModel(before, seed=0)
    m.submit(None, 1.0, 0)
    with pytest.raises(ValueError):
        m.change(after, at_s=0.9)  # before a submitted send time: would rewrite history
    rec = m.change(after, at_s=2.0)  # in the future: scheduled
    assert m.config == after  # the latest configuration
    assert m.pending_changes == ((2.0, after),)
    assert m.submit(None, 1.999, 1)[0].base_delay_s == 0.2
    assert m.pending_changes == ((2.0, after),)  # not reached yet
    assert m.submit(None, 2.0, 2)[0].base_delay_s == 0.5  # at the instant: new configuration
    assert m.pending_changes == ()
    assert (rec.old, rec.new) == (before, after)
    with pytest.raises(ValueError):
        m.change(LinkConfig(profile=ConstantDelay(0.1)), at_s=1.5)  # before the previous change


def test_change_at_last_send_time_affects_only_later_submissions():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.2)), seed=0)
    first = m.submit(None, 1.0, 0)[0]
    m.change(LinkConfig(profile=ConstantDelay(0.5)), at_s=1.0)
    second = m.submit(None, 1.0, 1)[0]
    assert (first.base_delay_s, second.base_delay_s) == (0.2, 0.5)


def test_runtime_ramp_applies_from_its_start():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.2)), seed=0)
    m.submit(None, 9.0, 0)
    ramp = RampDelay(start_s=10.0, end_s=13.0, from_s=0.2, to_s=0.7)
    m.change(LinkConfig(profile=ramp), at_s=10.0)
    got = {t: m.submit(None, t, 1)[0].base_delay_s for t in (10.0, 11.5, 13.0, 20.0)}
    assert got == pytest.approx({10.0: 0.2, 11.5: 0.45, 13.0: 0.7, 20.0: 0.7})


# -- accounting and determinism ----------------------------------------------------------------


def _random_session(seed: int, ops: int = 1500) -> tuple[LinkModel, list]:
    """Random submits, pops and setting changes driven by a test-side generator."""
    driver = np.random.default_rng(1000 + seed)
    cfg = LinkConfig(
        profile=ConstantDelay(0.05), jitter=NormalJitter(0.03), dup_p=0.1, loss=BernoulliLoss(0.1)
    )
    m = LinkModel(cfg, seed=seed)
    replace = dataclasses.replace
    changes = [
        lambda c, t: replace(c, profile=ConstantDelay(0.2)),
        lambda c, t: replace(c, profile=ConstantDelay(0.01), reorder=True),
        lambda c, t: replace(c, reorder=False, loss=GilbertElliottLoss(0.1, 0.3)),
        lambda c, t: replace(
            c,
            profile=RampDelay(t, t + 0.5, c.profile.delay_at(t), 0.3),
            jitter=ParetoJitter(0.01, 2.0),
        ),
        lambda c, t: replace(c, dup_p=0.5, jitter=NoJitter(), loss=NoLoss()),
    ]
    t, seq, log = 0.0, 0, []
    for _ in range(ops):
        r = driver.random()
        if r < 0.6:
            log.extend(m.submit(seq, t, seq))
            seq += 1
        elif r < 0.95:
            log.extend(m.pop_due(t))
        else:
            new = changes[driver.integers(len(changes))](m.config, t)
            log.append(m.change(new, at_s=t))
        t += float(driver.exponential(0.01))
        c = m.counters()
        assert c.submitted == c.delivered + c.dropped + c.queued
        assert c.duplicated == c.duplicates_delivered + c.queued_duplicates
        assert c.queued + c.queued_duplicates == len(m)
    return m, log


def test_accounting_invariant_under_random_operations():
    m, _ = _random_session(seed=7)
    m.pop_due(math.inf)
    c = m.counters()
    assert c.queued == c.queued_duplicates == 0 and m.next_release_s() is None
    assert c.submitted == c.delivered + c.dropped
    assert c.duplicated == c.duplicates_delivered
    assert c.dropped > 0 and c.duplicated > 0
    assert c.mean_latency_s >= c.mean_chosen_delay_s >= 0.0


def test_delay_statistics_of_delivered():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.2)), seed=0)
    assert m.counters().mean_chosen_delay_s is None
    run(m, 10)
    m.pop_due(math.inf)
    c = m.counters()
    assert c.delivered == 10
    assert c.mean_chosen_delay_s == pytest.approx(0.2)
    assert c.max_latency_s == pytest.approx(0.2)


def test_determinism_same_seed_same_records():
    _, a = _random_session(seed=3, ops=800)
    _, b = _random_session(seed=3, ops=800)
    _, c = _random_session(seed=4, ops=800)
    assert a == b
    assert a != c


def test_reset_and_reseed_reproduce():
    cfg = LinkConfig(profile=ConstantDelay(0.1), jitter=NormalJitter(0.02), dup_p=0.3)
    m = LinkModel(cfg, seed=9)
    first = run(m, 200)
    m.change(LinkConfig(profile=ConstantDelay(5.0)), at_s=1.0)
    m.reset()
    assert m.config == cfg and m.pending_changes == () and len(m) == 0
    assert run(m, 200) == first
    m.reseed(9)
    again = run(m, 200, t0_s=1.0)
    assert [d.jitter_s for d in again] == [d.jitter_s for d in first]


def test_common_random_numbers_across_jitter_settings():
    """Changing only the jitter leaves a seeded run's loss pattern unchanged."""
    a = LinkModel(LinkConfig(loss=BernoulliLoss(0.3)), seed=1)
    b = LinkModel(LinkConfig(loss=BernoulliLoss(0.3), jitter=ParetoJitter(0.1, 1.5)), seed=1)
    fa = [r.fate for r in run(a, 500)]
    fb = [r.fate for r in run(b, 500)]
    assert fa == fb


# -- configuration errors ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: ConstantDelay(-0.1), "delay_s"),
        (lambda: ConstantDelay(math.nan), "delay_s"),
        (lambda: ConstantDelay(math.inf), "delay_s"),
        (lambda: ConstantDelay("0.1"), "delay_s"),
        (lambda: StepsDelay(((0.0, 0.1), (0.0, 0.2))), "steps"),
        (lambda: StepsDelay(((0.0, -0.1),)), "steps"),
        (lambda: StepsDelay(()), "steps"),
        (lambda: RampDelay(1.0, 1.0, 0.1, 0.2), "end_s"),
        (lambda: RampDelay(0.0, 1.0, -0.1, 0.2), "from_s"),
        (lambda: SinusoidDelay(0.1, 0.2, 1.0), "amplitude_s"),
        (lambda: SinusoidDelay(0.5, 0.2, 0.0), "period_s"),
        (lambda: TraceDelay([0.0, 1.0, 1.0], [0.1, 0.2, 0.3]), "t_s"),
        (lambda: TraceDelay([0.0, 2.0, 1.0], [0.1, 0.2, 0.3]), "t_s"),
        (lambda: TraceDelay([0.0, 1.0], [0.1, -0.2]), "delay_s"),
        (lambda: TraceDelay([0.0, math.nan], [0.1, 0.2]), "t_s"),
        (lambda: TraceDelay([0.0, 1.0], [0.1]), "delay_s"),
        (lambda: TraceDelay([], []), "t_s"),
        (lambda: NormalJitter(-0.01), "std_s"),
        (lambda: UniformJitter(math.nan), "half_width_s"),
        (lambda: LognormalJitter(0.0, 0.5), "median_s"),
        (lambda: ParetoJitter(0.01, 0.0), "shape"),
        (lambda: BernoulliLoss(1.5), "p"),
        (lambda: BernoulliLoss(math.nan), "p"),
        (lambda: GilbertElliottLoss(-0.1, 0.5), "p_good_to_bad"),
        (lambda: GilbertElliottLoss(0.1, 0.5, loss_in_bad=2.0), "loss_in_bad"),
        (lambda: LinkConfig(dup_p=-0.1), "dup_p"),
        (lambda: LinkConfig(reorder=1), "reorder"),
        (lambda: LinkConfig(profile=0.5), "profile"),
        (lambda: LinkConfig(jitter=BernoulliLoss(0.1)), "jitter"),  # a kind of another family
        (lambda: LinkConfig(loss=NoJitter()), "loss"),
    ],
)
def test_value_type_errors_name_the_field(build, field):
    with pytest.raises(ConfigError) as e:
        build()
    assert e.value.field == field


def test_failed_change_changes_nothing():
    cfg = LinkConfig(profile=ConstantDelay(0.2))
    m = LinkModel(cfg, seed=0)
    m.submit(None, 1.0, 0)
    with pytest.raises(TypeError):
        m.change({"delay_s": 0.5}, at_s=1.0)  # the model takes typed configurations only
    for at_s in (math.nan, math.inf, 0.5):
        with pytest.raises(ValueError):
            m.change(LinkConfig(profile=ConstantDelay(0.5)), at_s=at_s)
    assert m.config == cfg and m.pending_changes == ()
    assert m.submit(None, 2.0, 1)[0].base_delay_s == 0.2


def test_model_rejects_untyped_config_and_seed():
    with pytest.raises(TypeError):
        LinkModel({"delay_s": 0.2}, seed=0)
    with pytest.raises(ValueError):
        LinkModel(LinkConfig(), seed=1.5)
    with pytest.raises(ValueError):
        LinkModel(LinkConfig(), seed=True)


def test_a_scenario_refuses_a_delay_above_max_age_however_brief():
    """The command path's largest delay is found exactly: a 1-ms spike to 2.5 s between two
    10-ms samples (which a sampled check missed) exceeds the gate's max_age of 2 s."""
    from teleop.experiment.scenario import Scenario
    from teleop.sim.gate import GateConfig

    spike = StepsDelay(((0.0, 0.1), (5.003, 2.5), (5.004, 0.1)))
    assert GateConfig().max_age_s == 2.0
    with pytest.raises(ConfigError, match="max_age_s"):
        Scenario(link=LinkConfig(spike))
    Scenario(link=LinkConfig(spike), gate=GateConfig(max_age_s=2.6))  # allowed above it
