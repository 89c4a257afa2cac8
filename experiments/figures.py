"""The images of the paper's Figures 3, 4, 6, 7 and 8, rendered by the renderer."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from experiments.output import save_image
from renderer import datasets
from renderer.render import RenderSettings, render


@dataclass(frozen=True)
class FigureImage:
    name: str
    dataset: str
    caption: str
    view: str = "parallel"
    rotate: tuple[float, float, float] = (-90.0, 180.0, 0.0)
    threshold: float | None = None  # None: the data set's default
    encode_threshold: float | None = None
    lod: str | None = None


FIGURES = (
    FigureImage("fig3_brain_perspective", "brain", "Figure 3: MRI brain, perspective",
                "perspective", (-90.0, 180.0, 0.0)),
    FigureImage("fig4_head_parallel", "head", "Figure 4: CT head, parallel", "parallel",
                (-90.0, 180.0, 0.0)),
    FigureImage("fig6a_hipip_t10", "hipip", "Figure 6a: HiPIP, threshold 10", threshold=10.0,
                rotate=(30.0, 30.0, 0.0)),
    FigureImage("fig6b_hipip_t120", "hipip", "Figure 6b: HiPIP, threshold 120 (interactive, "
                "encoding at 10)", threshold=120.0, encode_threshold=10.0,
                rotate=(30.0, 30.0, 0.0)),
    FigureImage("fig7a_lobster_t30", "lobster", "Figure 7a: lobster shell, threshold 30",
                threshold=30.0, rotate=(0.0, 0.0, 0.0)),
    FigureImage("fig7b_lobster_t90", "lobster", "Figure 7b: lobster meat, threshold 90 "
                "(interactive, encoding at 30)", threshold=90.0, encode_threshold=30.0,
                rotate=(0.0, 0.0, 0.0)),
    FigureImage("fig8a_f15_full", "f15", "Figure 8a: F15 stand-in, boundary from the full "
                "volume (m=2)", "perspective", (-60.0, 0.0, 30.0)),
    FigureImage("fig8b_f15_lowlod", "f15", "Figure 8b: F15 stand-in, boundary from the low "
                "LOD volume", "perspective", (-60.0, 0.0, 30.0), lod="f15-lod"),
)


def render_figure(fig: FigureImage, out: Path, image: int = 256) -> Path:
    vol = datasets.load_dataset(fig.dataset)
    thr = datasets.default_threshold(vol) if fig.threshold is None else fig.threshold
    lod = datasets.load_dataset(fig.lod) if fig.lod else None
    s = RenderSettings(image=image, view=fig.view, rotate=fig.rotate, threshold=thr,
                       encode_threshold=fig.encode_threshold, macrocell=1 if lod else 2)
    frame = render(vol, s, tf=datasets.transfer_function(vol, thr), low_lod=lod)
    return save_image(out / f"{fig.name}.png", frame.image)
