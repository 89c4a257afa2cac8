"""Numerical stability: the conservative-presence invariant under stress, and eq. 3-6 drift.

The property: for random small volumes (smooth, sharp boxes, 16-bit, 1e-30..1e30), thresholds
(often exactly a voxel value), views (axis-aligned, 45 degrees, 1e-6 degrees off an axis,
random), perspective eyes inside the volume, on cell faces/edges/vertices or 1e-6 voxel off
a face, spacing up to 1:1:10 and both projection dtypes, no visible sample lies outside its
pixel's [Zn, Zf] and the accelerated image equals brute force exactly.  The default suite
runs 50 examples; `make stress` runs 10,000.
"""

import argparse
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from experiments.studies import stability
from experiments.studies.stability import (
    GEOMETRIES,
    check,
    drift_rows,
    grazing_camera,
    stability_md,
    view_sweep,
)
from renderer.camera import make_camera
from renderer.classify import TransferFunction
from renderer.render import RenderSettings
from renderer.volume import Volume

ANGLES = [0.0, 45.0, 90.0, 180.0, 1e-6, 90.0 + 1e-6, -45.0]


def _data(kind: str, shape, rng) -> np.ndarray:
    d = rng.random(shape)
    for ax in range(3):
        d = (d + np.roll(d, 1, ax) + np.roll(d, -1, ax)) / 3
    d = (d - d.min()) / max(np.ptp(d), 1e-12)
    if kind == "box":  # a sharp box of 255: surfaces on voxel planes at threshold 255
        lo = [rng.integers(0, s) for s in shape]
        hi = [rng.integers(a, s) for a, s in zip(lo, shape, strict=True)]
        d = np.zeros(shape)
        d[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1, lo[2] : hi[2] + 1] = 255.0
        return d
    if kind == "uint16":
        return np.round(d * 65535.0)
    if kind == "wide":
        return 10.0 ** (d * 60.0 - 30.0)
    return d * 255.0


@st.composite
def stress_scenes(draw):
    shape = tuple(draw(st.integers(2, 9)) for _ in range(3))  # (z, y, x)
    kind = draw(st.sampled_from(["smooth", "box", "uint16", "wide"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    spacing = tuple(draw(st.sampled_from([1.0, 1.0, 2.5, 10.0])) for _ in range(3))
    vol = Volume(_data(kind, shape, rng), spacing=spacing)
    values = np.unique(vol.data)
    if draw(st.booleans()):  # exactly a voxel value
        thr = float(draw(st.sampled_from(values.tolist())))
    else:
        thr = float(values[0] + draw(st.floats(0, 1)) * (values[-1] - values[0]))
    tf = TransferFunction.ramp(
        thr,
        2.0 * max(float(values[-1]), thr) + 1e-3,
        alpha_max=draw(st.sampled_from([0.6, 1.0, 1e-4])),
    )
    view = draw(st.sampled_from(["parallel", "perspective"]))
    rot = tuple(draw(st.one_of(st.sampled_from(ANGLES), st.floats(-180, 180))) for _ in range(3))
    dims = vol.dims
    eye, z_near = None, 0.0
    if view == "perspective":
        where = draw(st.sampled_from(["outside", "inside", "on faces", "near a face"]))
        if where == "inside":
            eye = tuple(draw(st.floats(0, d - 1)) for d in dims)
        elif where == "on faces":  # integer coordinates: on cell faces, edges, vertices
            eye = tuple(
                float(draw(st.integers(0, d - 1)))
                if draw(st.booleans())
                else draw(st.floats(0, d - 1))
                for d in dims
            )
        elif where == "near a face":
            axis, gap = draw(st.integers(0, 2)), draw(st.sampled_from([-1e-6, 0.0, 1e-6]))
            eye = [(d - 1) / 2 for d in dims]
            eye[axis] = draw(st.sampled_from([gap, dims[axis] - 1 - gap]))
            eye = tuple(eye)
        z_near = draw(st.sampled_from([0.05, 0.05, 1e-6]))
    s = RenderSettings(
        image=draw(st.integers(4, 21)),
        view=view,
        rotate=rot,
        macrocell=draw(st.integers(1, 3)),
        template=draw(st.sampled_from(["low", "middle", "high"])),
        ert=draw(st.sampled_from([0.95, 1.0])),
        step=draw(st.sampled_from([1.0, 0.5, 0.7])),
        shading=draw(st.booleans()),
        eye=eye,
        fov_deg=draw(st.sampled_from([30.0, 90.0, 170.0])),
        proj_dtype=draw(st.sampled_from(["float32", "float64"])),
    )
    cam = make_camera(
        dims, spacing, view, rot, s.image, s.fov_deg, s.eye_distance, eye, z_near=z_near
    )
    return vol, s, tf, cam


def _invariant(scene) -> None:
    vol, s, tf, cam = scene
    r = check(vol, s, tf, cam)
    assert r["violations"] == 0, (r, s)
    assert r["diff"] == 0.0, (r, s)
    assert r["slack"] >= 0.0


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stress_scenes())
def test_conservative_presence_stressed(scene):
    _invariant(scene)


@pytest.mark.long
@settings(max_examples=10_000, deadline=None, suppress_health_check=list(HealthCheck))
@given(stress_scenes())
def test_conservative_presence_stressed_long(scene):
    _invariant(scene)


def test_drift_float64_within_margin():
    geoms = {
        "rod 1024x8x8": GEOMETRIES["rod 1024x8x8"],
        "comb 256x16x4, spacing 1:1:10": (256, 16, 4, 2, (1.0, 1.0, 10.0)),
    }
    rows = drift_rows(geoms, view_sweep(quick=True))
    f64 = [r for r in rows if r["dtype"] == "float64"]
    assert len(f64) == 2 * len(view_sweep(quick=True))
    bad = [r for r in f64 if not r["ok"]]
    assert not bad, bad
    assert max(r["drift_px"] for r in f64) > 0  # the long runs do accumulate rounding
    f32 = [r for r in rows if r["dtype"] == "float32"]
    assert min(r["margin"] for r in f32) > max(r["margin"] for r in f64)


def test_grazing_camera_pixel_centres_on_voxel_planes():
    dims = (5, 7, 6)
    for axes, signs, pixel in [((0, 1, 2), (1, 1, 1), 1.0), ((1, 2, 0), (1, -1, 1), 0.5)]:
        cam = grazing_camera(dims, axes, signs, pixel)
        fr = cam.ray_frame()
        px, py = np.meshgrid(np.arange(cam.image), np.arange(cam.image))
        o = fr[0] + px[..., None] * fr[1] + py[..., None] * fr[2]
        for a in axes[:2]:
            assert np.array_equal(o[..., a] / pixel, np.round(o[..., a] / pixel))
        assert o[..., axes[0]].min() == 0.0 and o[..., axes[0]].max() >= dims[axes[0]] - 1


def test_every_case_generates_a_valid_scene():
    assert len(stability.CASES) == 10
    for name, _, gen in stability.CASES:
        label, vol, s, tf, cam = next(iter(gen(True)))
        r = check(vol, s, tf, cam)
        assert r["violations"] == 0 and r["diff"] == 0.0, (name, label, r)


def test_cli_writes_json_and_md(tmp_path, monkeypatch, capsys):
    row = stability._row("c", "p", "m", 0.0, 0, True, "-")
    fake = dict(quick=True, elapsed_s=0.1, drift_s=0.05, drift=[], variants=[], rows=[row])
    fake.update(bugs=[], errors=[])
    monkeypatch.setattr(stability, "run_stability", lambda quick=False: fake)
    parser = argparse.ArgumentParser()
    stability.add_parser(parser.add_subparsers(dest="cmd"))
    a = parser.parse_args(["stability", "--out", str(tmp_path), "--quick", "--json"])
    assert a.func(a) == 0
    assert json.loads(capsys.readouterr().out)["rows"][0]["case"] == "c"
    assert json.loads((tmp_path / "stability.json").read_text())["quick"] is True
    md = (tmp_path / "stability.md").read_text()
    assert "| c | p | m | 0 | 0 | yes | - |" in md and md == stability_md(fake)
