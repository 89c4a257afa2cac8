"""The paper's experimental settings (section 4) as renderable scenes, and the threshold rule.

Thresholds for the substitute data sets are not tuned per cell: brain and head take the
threshold whose boundary-cell fraction is closest to the paper's (3.1% and 3.2%); HiPIP and
the lobster take the paper's own thresholds (10/120, 30/90); the aircraft is classified
binary at half coverage (128).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from renderer import datasets
from renderer.render import RenderSettings, render
from renderer.trace import Trace

TARGETS_FILE = Path(__file__).with_name("targets.json")  # copied from shared/paper/targets.json
VIEW = (-90.0, 180.0, 0.0)  # front view, as in Figures 3 and 4
FIG_VIEWS = {"hipip": (30.0, 30.0, 0.0), "lobster": (0.0, 0.0, 0.0), "f15": (-60.0, 0.0, 30.0)}


def targets() -> dict:
    """The paper's numbers (transcribed from its tables into targets.json)."""
    return json.loads(TARGETS_FILE.read_text())


def boundary_fraction_curve(data: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Fraction of cells that are boundary cells (some, not all voxels >= t) for each t."""
    cmin = np.minimum.reduce([data[:-1], data[1:]])
    cmin = np.minimum(cmin[:, :-1], cmin[:, 1:])
    cmin = np.minimum(cmin[:, :, :-1], cmin[:, :, 1:])
    cmax = np.maximum.reduce([data[:-1], data[1:]])
    cmax = np.maximum(cmax[:, :-1], cmax[:, 1:])
    cmax = np.maximum(cmax[:, :, :-1], cmax[:, :, 1:])
    face = np.zeros(cmin.shape, bool)
    face[[0, -1]] = face[:, [0, -1]] = face[:, :, [0, -1]] = True
    lo = np.sort(cmin.ravel())
    hi = np.sort(cmax.ravel())
    lo_face = np.sort(cmin[face])
    n = lo.size
    # boundary iff cmin < t <= cmax, or all voxels >= t on the volume's faces
    above_max = n - np.searchsorted(hi, thresholds, side="left")
    above_min = n - np.searchsorted(lo, thresholds, side="left")
    face_full = lo_face.size - np.searchsorted(lo_face, thresholds, side="left")
    return (above_max - above_min + face_full) / n


@lru_cache(maxsize=8)
def threshold_for_fraction(name: str, fraction: float) -> float:
    """The first integer threshold, from the data set's default (its outer surface) upwards,
    whose boundary-cell fraction lies within 1% of ``fraction``; else the closest one."""
    vol = datasets.load_dataset(name)
    lo = datasets.default_threshold(vol)
    cand = np.arange(np.floor(lo), np.ceil(vol.data.max()), 1.0)
    err = np.abs(boundary_fraction_curve(vol.data, cand) - fraction)
    near = np.flatnonzero(err <= 0.01 * fraction)
    return float(cand[near[0]] if near.size else cand[int(np.argmin(err))])


def rule_threshold(dataset: str) -> float:
    """The README's threshold rule: brain and head by the paper's boundary-cell fraction,
    HiPIP and the lobster the paper's (lower) thresholds, the aircraft 128, others the
    data set's default."""
    tg = targets()
    frac = {"brain": "table1_mri_brain", "head": "table2_ct_head"}
    low = {"hipip": "table4_hipip", "lobster": "table5_lobster"}
    if dataset in frac:
        return threshold_for_fraction(dataset, tg[frac[dataset]]["boundary_cell_fraction"])
    if dataset in low:
        return float(tg[low[dataset]]["threshold_low"])
    if dataset in ("f15", "f15-lod"):
        return 128.0
    return float(datasets.default_threshold(dataset))


@dataclass(frozen=True)
class Scene:
    dataset: str
    threshold: float
    view: str = "parallel"
    rotate: tuple[float, float, float] = VIEW
    adaptive: bool = False
    encode_threshold: float | None = None
    macrocell: int = 2
    lod: str | None = None
    image: int = 256

    def settings(self) -> RenderSettings:
        return RenderSettings(image=self.image, view=self.view, rotate=self.rotate,
                              threshold=self.threshold, encode_threshold=self.encode_threshold,
                              macrocell=self.macrocell, adaptive=self.adaptive)


_TRACES: dict = {}


def trace_of(scene: Scene) -> tuple[Trace, dict]:
    """Render a scene once (cached) and return its trace and stats."""
    hit = _TRACES.get(scene)
    if hit is None:
        vol = datasets.load_dataset(scene.dataset)
        lod = datasets.load_dataset(scene.lod) if scene.lod else None
        tf = datasets.transfer_function(vol, scene.threshold)
        f = render(vol, scene.settings(), tf=tf, trace=True, low_lod=lod)
        hit = (f.trace, f.stats)
        _TRACES[scene] = hit
    return hit
