"""The high threshold's readings: the declared one is the one the tables use, and the
two-thirds rule lands where our copies keep two thirds of the boundary cells."""

from experiments.paper.readings import READINGS, TABLE_OF, two_thirds_threshold
from experiments.paper.scenes import boundary_fraction_curve, paper_scene, targets
from renderer import datasets


def test_the_tables_reading_is_the_one_the_scenes_use():
    for name, reads in READINGS.items():
        assert reads[0][2] == paper_scene(f"{name}-high").threshold
        assert reads[0][2] == targets()[TABLE_OF[name]]["threshold_high"]
    assert [r[2] for r in READINGS["hipip"][:2]] == [120.0, 100.0]


def test_two_thirds_rule_keeps_two_thirds_of_the_boundary_cells():
    for name in READINGS:
        t = two_thirds_threshold(name)
        low = targets()[TABLE_OF[name]]["threshold_low"]
        data = datasets.load_dataset(name).data
        f = boundary_fraction_curve(data, [float(low), t - 1, t, t + 1])
        r = f / f[0]
        assert abs(r[2] - 2 / 3) <= min(abs(r[1] - 2 / 3), abs(r[3] - 2 / 3)) + 1e-12
        assert abs(r[2] - 2 / 3) < 0.02 and t > low
