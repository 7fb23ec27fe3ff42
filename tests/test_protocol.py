"""Constriction probabilities (Eq. 7-8), the floored variant, and exact idle-step skipping."""
import math

import numpy as np
import pytest
from scipy import stats

from agf_net.protocol import constriction_probability, literal_step, next_event


def test_probability_positive_beta_by_hand():
    sigma = np.array([0.2, -0.1, 0.1, 0.0])
    P, smax = constriction_probability(sigma, beta=10.0, alpha=1.0, p=3)
    assert smax == 0.2
    # 1 + 10 * (-0.5)^3 = -0.25 < 0: set to 0
    expected = [(1 + 10 * 1.0) / (11 * 4), 0.0, (1 + 10 * 0.125) / 44, 1 / 44]
    np.testing.assert_allclose(P, expected, rtol=1e-14)


def test_probability_negative_beta_by_hand_and_clamping():
    sigma = np.array([0.2, -0.1, 0.1, -0.05])
    P, smax = constriction_probability(sigma, beta=-10.0, alpha=1.0, p=3)
    assert smax == pytest.approx(0.1)  # maximal compression
    # (sigma/smax)^3: 8, -1, 1, -0.125 ; 1 + beta * that: -79 -> clamped to 0, 11, -9 -> 0, 2.25
    np.testing.assert_allclose(P, [0.0, 11 / 44, 0.0, 2.25 / 44], rtol=1e-14)


def test_probability_beta_zero_is_uniform():
    P, smax = constriction_probability(np.array([0.3, -0.2, 0.0]), beta=0.0, alpha=1.0)
    np.testing.assert_allclose(P, 1 / 3)
    # Eq. (8) with sign(0) = 0: exactly 0.0, written as such in events.csv (a max over the
    # -0.0 entries of 0 * sigma gave -0.0: a helper's find)
    _, smax = constriction_probability(np.array([-0.3, -0.2]), beta=0.0)
    assert smax == 0.0 and math.copysign(1.0, smax) == 1.0


def test_probability_stop_when_normalisation_not_positive():
    P, smax = constriction_probability(np.array([-0.1, -0.2]), beta=1e4)
    assert P is None and smax == pytest.approx(-0.1)
    P, smax = constriction_probability(np.array([0.1, 0.2]), beta=-1e4)
    assert P is None


def test_floored_probability_by_hand():
    scale = 0.5
    sigma = np.array([0.5, -0.5, 0.25])
    P, snorm = constriction_probability(sigma, beta=250.0, alpha=1.0, p=3, probability="floored",
                                        stress_scale=scale, floor=1.0)
    assert snorm == scale
    base = 1 / (251 * 3)
    np.testing.assert_allclose(P, [251 * base, 1 * base, (1 + 250 / 8) * base], rtol=1e-14)


def _literal_event(P, rng):
    idle = 0
    while True:
        s = literal_step(P, rng)
        if s.size:
            return idle, s
        idle += 1


@pytest.mark.parametrize("P", [np.array([0.01, 0.05, 0.1, 0.02, 0.0, 0.03]),
                               np.array([0.4, 0.7, 0.05])])
def test_idle_skipping_matches_literal_loop(P):
    """Seeded statistical test: exact skipping vs the literal step-by-step loop vs analytic laws."""
    m = 20000
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(2)
    exact = [next_event(P, rng_a) for _ in range(m)]
    lit = [_literal_event(P, rng_b) for _ in range(m)]
    q = float(np.prod(1 - P))
    for sample in (exact, lit):
        idle = np.array([e[0] for e in sample])
        # idle steps are geometric: mean q / (1 - q)
        assert idle.mean() == pytest.approx(q / (1 - q), rel=0.05, abs=0.02)
        # who constricts: P(i in S | S nonempty) = P_i / (1 - q)
        member = np.zeros(P.size)
        for _, s in sample:
            member[s] += 1
        expected = P / (1 - q)
        se = np.sqrt(expected * (1 - expected) / m) + 1e-12
        assert np.all(np.abs(member / m - expected) < 5 * se + 1e-12)
    # distribution of idle counts and of set sizes: two-sample chi-square tests
    def table(values, bins):
        return np.array([np.sum(np.minimum(values, bins[-1]) == b) for b in bins])

    idle_a = np.array([e[0] for e in exact]); idle_b = np.array([e[0] for e in lit])
    bins = list(range(0, 12))
    t = np.array([table(idle_a, bins), table(idle_b, bins)])
    t = t[:, t.sum(axis=0) > 0]
    assert stats.chi2_contingency(t)[1] > 1e-3
    size_a = np.array([e[1].size for e in exact]); size_b = np.array([e[1].size for e in lit])
    sbins = list(range(1, P.size + 1))
    t = np.array([table(size_a, sbins), table(size_b, sbins)])
    t = t[:, t.sum(axis=0) > 0]
    assert stats.chi2_contingency(t)[1] > 1e-3
    # exact law of the set size given an event, e.g. P(|S| = 1 | event)
    p1 = sum(P[i] * np.prod(np.delete(1 - P, i)) for i in range(P.size)) / (1 - q)
    assert np.mean(size_a == 1) == pytest.approx(p1, abs=5 * math.sqrt(p1 * (1 - p1) / m))


def test_next_event_edge_cases():
    rng = np.random.default_rng(0)
    idle, s = next_event(np.zeros(4), rng)
    assert idle == -1 and s.size == 0
    idle, s = next_event(np.array([1.0, 0.0, 1.0]), rng)
    assert idle == 0 and s.tolist() == [0, 2]
    # tiny probabilities: long idle stretches, still exact (no overflow, no zero division)
    idle, s = next_event(np.full(3, 1e-12), np.random.default_rng(3))
    assert idle > 1e9 and s.size >= 1


def test_sampling_is_reproducible():
    P = np.array([0.1, 0.2, 0.05])
    a = [next_event(P, np.random.default_rng(5)) for _ in range(3)]
    b = [next_event(P, np.random.default_rng(5)) for _ in range(3)]
    assert all(x[0] == y[0] and np.array_equal(x[1], y[1]) for x, y in zip(a, b))


def test_overflowing_terms_saturate_and_nan_is_refused():
    """(sigma/scale)^p beyond double precision saturates P at 0 or 1 (no warning); the floored
    probability at beta = 0 is uniform whatever the scale; a NaN probability is an error."""
    import warnings

    from agf_net.errors import InputError

    s = np.array([0.1, -0.2, 0.3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        P, _ = constriction_probability(s, 0.0, probability="floored", stress_scale=1e-308)
        assert P.tolist() == [1 / 3] * 3
        P, _ = constriction_probability(s, 5.0, probability="floored", stress_scale=1e-308)
        assert P[0] == P[2] == 1.0 and 0 < P[1] < 1
        P, _ = constriction_probability(s, 1e4, alpha=1e308)
        assert P.tolist() == [1.0, 0.0, 1.0]
        P, _ = constriction_probability(s, 1e4, p=1000001)
        assert np.all((P >= 0) & (P <= 1))
    with pytest.raises(InputError, match="stress is NaN"):
        constriction_probability(np.array([0.1, np.nan]), 1e4, probability="floored")


# From a mutation audit (twenty-first session): each test kills a mutant that survived the suite.
def test_floored_probability_negative_beta_by_hand():
    """P = alpha max(floor, 1 + beta (s/scale)^p) / ((1 + beta) N_A), beta = -0.5 (allowed: > -1).
    The suite's only floored case has beta > 0, where 1 + beta = 1 + |beta|."""
    from agf_net.protocol import constriction_probability
    sigma = np.array([0.5, -0.5, 0.25])
    P, snorm = constriction_probability(sigma, beta=-0.5, alpha=1.0, p=3, probability="floored",
                                        stress_scale=0.5, floor=1.0)
    # (s/scale)^3 = 1, -1, 1/8 ; 1 + beta * that = 0.5, 1.5, 0.9375 ; floored at 1: 1, 1.5, 1
    np.testing.assert_allclose(P, np.array([1.0, 1.5, 1.0]) / (0.5 * 3), rtol=1e-14)
