"""`presence-sim bench`'s side-by-side suite: what it reports, on a tiny run."""

import pytest

from experiments.bench import suite as bench


def test_paired_ratios_are_taken_within_each_round():
    rounds = [{"presence_1t": 2.0, "brute_1t": 8.0, "presence_2t": 1.0, "brute_2t": 5.0,
               "volpack": 1.0, "probe": 1.9},
              {"presence_1t": 4.0, "brute_1t": 12.0, "presence_2t": 2.5, "brute_2t": 10.0}]
    got = bench._paired(rounds, 2)
    assert got["speedup_vs_brute_1t"] == [4.0, 3.0]
    assert got["speedup_vs_brute_2t"] == [5.0, 4.0]
    assert got["thread_speedup"] == [2.0, 1.6]
    assert got["ours_1t_over_volpack"] == [2.0]  # only the round VolPack ran in
    assert got["compute_probe_thread_speedup"] == [1.9]
    assert "ours_1t_over_volpack" not in bench._paired(rounds[1:], 2)
    assert "thread_speedup" not in bench._paired(rounds, 1)


@pytest.mark.slow
def test_suite_reports_each_round_and_the_same_image_at_every_thread_count():
    r = bench.run_suite(datasets=("hipip",), image=16, repeat=2, threads=2, peers=False,
                        rounds=2, small=False, first_frame=False)
    e = r["datasets"]["hipip"]
    paired = e["paired_by_round"]
    assert len(paired["speedup_vs_brute_1t"]) == 2 and len(paired["thread_speedup"]) == 2
    assert len(paired["compute_probe_thread_speedup"]) == 2
    assert all(x > 0 for v in paired.values() for x in v)
    ms = e["methods"]
    assert ms["presence_2t"]["identical_to_one_thread"]
    assert ms["presence_1t"]["same_image_as_brute_force"]
    assert ms["presence_1t"]["frame"]["n"] == 2
    assert "within each round" in bench.format_suite(r)
    assert "| hipip | " in bench.format_suite_markdown(r).split("Ratios within each round")[1]
