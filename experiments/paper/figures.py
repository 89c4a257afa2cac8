"""The images of the paper's Figures 3, 4, 6, 7 and 8: the timed scenes themselves.

Each figure is one of the declared scenes of ``experiments.paper.scenes`` (the frame a table row
times), so a picture and its table cell can never disagree about threshold, transfer
function, view or camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from experiments.paper.scenes import paper_scene, render_scene
from experiments.support.output import save_image


@dataclass(frozen=True)
class FigureImage:
    name: str
    scene: str  # a key of experiments.paper.scenes.paper_scene
    caption: str
    view: str = "parallel"


FIGURES = (
    FigureImage("fig3_brain_perspective", "brain", "Figure 3: MRI brain, perspective",
                "perspective"),
    FigureImage("fig4_head_parallel", "head", "Figure 4: CT head, parallel"),
    FigureImage("fig6a_hipip_t10", "hipip-low", "Figure 6a: HiPIP, threshold 10"),
    FigureImage("fig6b_hipip_t120", "hipip-interactive", "Figure 6b: HiPIP, threshold 120 "
                "(interactive, encoding at 10)"),
    FigureImage("fig7a_lobster_t30", "lobster-low", "Figure 7a: lobster shell, threshold 30"),
    FigureImage("fig7b_lobster_t90", "lobster-interactive", "Figure 7b: lobster meat, "
                "threshold 90 (interactive, encoding at 30)"),
    FigureImage("fig8a_f15_full", "f15", "Figure 8a: F15 stand-in, boundary from the full "
                "volume (m=2)", "perspective"),
    FigureImage("fig8b_f15_lowlod", "f15-lowlod", "Figure 8b: F15 stand-in, boundary from "
                "the low LOD volume", "perspective"),
)


def render_figure(fig: FigureImage, out: Path, image: int = 256) -> Path:
    frame = render_scene(paper_scene(fig.scene, fig.view, image=image), trace=False)
    return save_image(out / f"{fig.name}.png", frame.image)
