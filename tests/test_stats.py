"""The bootstrap intervals of snce_nav.eval.stats on data of known distribution."""
import numpy as np
import pytest

from snce_nav.eval.stats import (Interval, StatsError, bootstrap_interval, case_values, paired_difference,
                                 per_seed_case)


def _two_way(rng, seeds=5, checkpoints=2, cases=500, base=None, seed_sd=0.2):
    """Collisions whose rate varies by case (Beta, mean 0.1) and by training seed (log-normal factor):
    the expected rate of the population of seeds and cases is 0.1 * exp(seed_sd^2 / 2)."""
    pc = rng.beta(0.5, 4.5, size=cases) if base is None else base
    ps = np.exp(rng.normal(0.0, seed_sd, size=seeds))[:, None, None]
    p = np.clip(pc[None, None, :] * ps, 0.0, 1.0)
    return (rng.random((seeds, checkpoints, cases)) < p).astype(float)


def test_the_interval_covers_the_true_rate_about_95_percent_of_the_time():
    rng = np.random.default_rng(7)
    true = 0.1 * np.exp(0.02)
    hits = sum(iv.lo <= true <= iv.hi for iv in
               (bootstrap_interval(_two_way(rng), replicates=500, seed=r) for r in range(120)))
    assert 0.85 <= hits / 120 <= 0.99


def test_the_mean_is_the_plain_mean_and_constant_data_give_a_point():
    x = np.random.default_rng(0).random((5, 3, 50))
    assert bootstrap_interval(x).mean == pytest.approx(x.mean())
    iv = bootstrap_interval(np.full((5, 2, 40), 0.25))
    assert iv.lo == iv.hi == iv.mean == 0.25
    assert bootstrap_interval(x, seed=3) == bootstrap_interval(x, seed=3)  # reproducible
    assert per_seed_case(x).shape == (5, 50)


def test_more_cases_give_a_narrower_interval():
    rng = np.random.default_rng(1)
    x = (rng.random((5, 1, 2000)) < 0.1).astype(float)
    small, large = bootstrap_interval(x[:, :, :200]), bootstrap_interval(x)
    assert large.hi - large.lo < 0.6 * (small.hi - small.lo)


def test_a_paired_difference_is_narrower_than_an_unpaired_one_when_cases_are_shared():
    rng = np.random.default_rng(2)
    base = rng.beta(0.1, 0.9, size=500)  # hard cases collide for every model, easy ones for none
    a, b = _two_way(rng, base=base, seed_sd=0.05), _two_way(rng, base=base * 0.6, seed_sd=0.05)
    paired, unpaired = paired_difference(a, b), paired_difference(a, b, paired=False)
    assert paired.mean == unpaired.mean == pytest.approx(a.mean() - b.mean())
    assert paired.hi - paired.lo < 0.8 * (unpaired.hi - unpaired.lo)
    assert paired.excludes_zero()
    same = paired_difference(a, a)
    assert same.lo == same.hi == 0.0 and not same.excludes_zero()


def test_bad_shapes_are_refused_naming_the_problem():
    with pytest.raises(StatsError, match="seeds, checkpoints, cases"):
        bootstrap_interval(np.zeros((5, 500)))
    with pytest.raises(StatsError, match="NaN"):
        bootstrap_interval(np.full((2, 1, 3), np.nan))
    with pytest.raises(StatsError, match="same cases"):
        paired_difference(np.zeros((5, 1, 10)), np.zeros((5, 1, 11)))
    with pytest.raises(StatsError, match="as many seeds"):
        paired_difference(np.zeros((5, 1, 10)), np.zeros((4, 1, 10)))


def test_case_values_read_run_json_evaluations():
    def run(outcomes, seeds=(1, 2, 3)):
        return {"cases": {"seeds": list(seeds), "outcome": outcomes, "reward": [[0.5, 0.25, -0.25]] * len(outcomes)}}
    runs = [run(["SCT", "SSC"]), run(["CCS", "SST"])]
    col = case_values(runs, "collision")
    assert col.shape == (2, 2, 3) and col[0, 0].tolist() == [0, 1, 0] and col[1, 0].tolist() == [1, 1, 0]
    assert case_values(runs, "reward")[1, 1].tolist() == [0.5, 0.25, -0.25]
    with pytest.raises(StatsError, match="different cases"):
        case_values([run(["SCT"]), run(["SCT"], seeds=(4, 5, 6))], "collision")
    with pytest.raises(StatsError, match="no per-case results"):
        case_values([{"evaluation": {"collision_mean": 0.0}}], "collision")
    assert Interval(0.034, 0.02, 0.05).format(100) == "3.40 [2.00, 5.00]"


def test_a_ratio_interval_pools_unequal_units_and_a_paired_ratio_difference_of_equals_is_zero():
    from snce_nav.eval.stats import paired_ratio_difference, ratio_interval

    # one long case with no hits and one short case all hits: the pooled share is 2/12, not the mean share 1/2
    iv = ratio_interval([[0, 2]], [[10, 2]], replicates=400)
    assert iv.mean == pytest.approx(2 / 12) and 0.0 <= iv.lo < iv.mean < iv.hi <= 1.0
    rng = np.random.default_rng(3)
    den = rng.integers(20, 60, size=(5, 300))
    num = rng.binomial(den, 0.02)
    assert ratio_interval(num, den).mean == pytest.approx(num.sum() / den.sum())
    assert ratio_interval(den, den) == Interval(1.0, 1.0, 1.0)  # a constant ratio is a point
    d = paired_ratio_difference(num, den, num, den)
    assert d.mean == d.lo == d.hi == 0.0
    other = rng.binomial(den, 0.04)
    diff = paired_ratio_difference(other, den, num, den)
    assert diff.excludes_zero() and diff.lo < 0.02 < diff.hi
    with pytest.raises(StatsError, match="same seeds x cases"):
        paired_ratio_difference(num[:4], den[:4], num, den)
    with pytest.raises(StatsError, match="one shape"):
        ratio_interval(num, den[:, :10])
    with pytest.raises(StatsError, match="sum to zero"):
        ratio_interval([[0, 0]], [[0, 0]])
