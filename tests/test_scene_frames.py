"""A data set name draws one frame everywhere: ``render NAME`` and ``simulate NAME`` take the
same scene (threshold, transfer function, view) from ``experiments.paper.scenes``."""

import json

from experiments.cli import main
from experiments.paper.scenes import scene_for, work_of


def _json(capsys, *argv) -> dict:
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_render_and_simulate_brain_report_the_same_scene(capsys):
    rend = _json(capsys, "render", "brain", "--image", "32", "--json")
    sim = _json(capsys, "simulate", "brain", "--image", "32", "--cpus", "1", "--json")
    scene = sim["header"]["scene"]
    assert rend["scene"] == scene and scene["dataset"] == "brain" and scene["image"] == 32
    assert rend["what"] == sim["header"]["what"] and "not a paper scene" not in rend["what"]
    assert rend["threshold"] == scene["threshold"] == scene_for("brain").threshold
    assert scene["alpha_max"] < 0.6  # the fitted translucent skin, not the registry's ramp
    work = work_of(scene_for("brain", image=32))  # the frame simulate timed
    for key in ("boundary_cells", "rays", "samples"):
        assert rend[key] == work[key], key
    assert rend["boundary_fraction"] == work["boundary_fraction"]


def test_an_override_leaves_the_paper_scene_and_says_so(capsys):
    rend = _json(capsys, "render", "hipip", "--image", "24", "--threshold", "30", "--json")
    sim = _json(capsys, "simulate", "hipip", "--image", "24", "--threshold", "30", "--cpus",
                "1", "--json")
    assert rend["what"] == sim["header"]["what"]
    assert "not a paper scene: --threshold" in rend["what"] and rend["threshold"] == 30.0
    assert rend["scene"]["rotate"] == list(scene_for("hipip").rotate)  # still the scene's view
    ert = _json(capsys, "render", "hipip", "--image", "24", "--ert", "0.9", "--json")
    assert "not a paper scene: --ert" in ert["what"]
    assert ert["threshold"] == scene_for("hipip").threshold
