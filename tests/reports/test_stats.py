"""Wilson intervals, exact McNemar p-values, Holm's correction and pairing, against values computed by hand."""

import pytest

from pipeline.reports.stats import adjust, by_episode, holm, mcnemar_exact, paired, wilson


def test_wilson_against_hand_computed():
    # 20/100, z = 1.96: centre (0.2 + z^2/200) / (1 + z^2/100) = 0.21110,
    # half-width z * sqrt(0.2 * 0.8 / 100 + z^2 / 40000) / (1 + z^2/100) = 0.07773 -> [13.34, 28.88]
    lo, hi = wilson(20, 100)
    assert (round(lo, 1), round(hi, 1)) == (13.3, 28.9)
    assert lo == pytest.approx(13.337, abs=0.01) and hi == pytest.approx(28.883, abs=0.01)
    # 0/10: the lower end is 0 and the upper end is (z^2/10) / (1 + z^2/10) = 0.38415 / 1.38415 = 27.75%
    lo, hi = wilson(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-9) and hi == pytest.approx(27.75, abs=0.01)
    # 6/10: centre (0.6 + 0.19207) / 1.38415 = 0.57225, half-width 1.96 * sqrt(0.024 + 0.0096) / 1.38415 = 0.25957
    lo, hi = wilson(6, 10)
    assert lo == pytest.approx(31.27, abs=0.01) and hi == pytest.approx(83.18, abs=0.01)


def test_mcnemar_exact_against_hand_computed():
    # b=1, c=6: two-sided binomial(7, 1/2) tail, 2 * (C(7,0) + C(7,1)) / 2^7 = 2 * 8 / 128 = 0.125
    assert mcnemar_exact(1, 6) == pytest.approx(0.125)
    assert mcnemar_exact(6, 1) == pytest.approx(0.125)
    # b=6, c=0: 2 / 2^6 = 0.03125; b=10, c=0: 2 / 2^10
    assert mcnemar_exact(6, 0) == pytest.approx(0.03125)
    assert mcnemar_exact(10, 0) == pytest.approx(2 / 1024)
    # b=1, c=3: 2 * (1 + 4) / 16 = 0.625
    assert mcnemar_exact(1, 3) == pytest.approx(0.625)
    assert mcnemar_exact(0, 0) == 1.0  # no discordant pair


def test_holm_step_down_against_hand_computed():
    # sorted 0.01, 0.03, 0.04 times 3, 2, 1 = 0.03, 0.06, 0.04; running max -> 0.03, 0.06, 0.06
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm([]) == []


def _recs(*outcomes: tuple[str, bool]) -> list[dict]:
    return [{"episode_id": e, "success": s} for e, s in outcomes]


def test_pairs_by_episode_id_and_counts_each_side():
    ref = by_episode(_recs(("a", True), ("b", True), ("c", False), ("d", True)), "x")
    # the other method's records in another order, and one episode ("z") the reference did not run
    other = by_episode(_recs(("c", True), ("z", True), ("a", False), ("d", False), ("b", True)), "x")
    t = paired(ref, other)
    # shared a, b, c, d: ref only a, d (b = 2); other only c (c = 1); b both; z unpaired. b != c, so a swap shows
    assert (t.pairs, t.ref_only, t.other_only) == (4, 2, 1)
    assert t.p == pytest.approx(1.0)  # binomial(3, 1/2) two-sided at 2 of 3: 2 * (1 + 3) / 8, capped at 1
    assert paired(ref, by_episode([], "x")).pairs == 0
    # the same episode ids on two splits are different episodes, with different outcomes
    ref2 = {**by_episode(_recs(("a", True), ("b", True)), "s1"), **by_episode(_recs(("a", False)), "s2")}
    other2 = {
        **by_episode(_recs(("a", False), ("b", True)), "s1"),
        **by_episode(_recs(("a", True), ("c", True)), "s2"),
    }
    # by (split, id): shared (s1,a) ref only, (s1,b) both, (s2,a) other only -> 3 pairs, 1:1. Keyed by id alone,
    # s2's "a" would overwrite s1's: ref {a: F, b: T}, other {a: T, b: T, c: T} -> 2 pairs, 0:1
    t2 = paired(ref2, other2)
    assert (t2.pairs, t2.ref_only, t2.other_only) == (3, 1, 1)


def test_adjust_writes_holm_into_each_test():
    tests = [paired({("s", "a"): True}, {("s", "a"): False}) for _ in range(2)]  # b=1, c=0: p = 1
    tests.append(paired({("s", e): True for e in "abcdefgh"}, {("s", e): False for e in "abcdefgh"}))  # 2/256
    adjust(tests)
    assert tests[2].p == pytest.approx(2 / 256) and tests[2].p_holm == pytest.approx(3 * 2 / 256)
    assert [t.p_holm for t in tests[:2]] == [1.0, 1.0]
