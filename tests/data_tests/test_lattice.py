"""Lattice feature tables: bit-for-bit with the render-and-backbone path, cached by every key."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import pytest
import torch

from eyerl.data import assets_dir
from eyerl.data.lattice import (
    GazeLattice,
    TableBuilder,
    TableError,
    backbone_key,
    render_target_views,
    scene_targets,
)
from eyerl.envs import EyeActionSet, make_search_env
from eyerl.models import PRESETS

PANO = assets_dir() / "venice_sunset_1024x512.hdr"
#: A small lattice (30 deg steps, +-30 elevation) keeps the tiny backbone's tables quick.
LATTICE = GazeLattice(
    step_deg=30.0, elevation_limits_deg=(-30.0, 30.0), target_step_deg=(30.0, 15.0)
)


class CountingBackbone(torch.nn.Module):
    """The tiny preset's backbone, counting the crops it encodes."""

    def __init__(self, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.inner = PRESETS["tiny"].backbone.setup(PRESETS["tiny"].pyramid.resolution)
        self.crops = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.crops += len(x)
        return self.inner(x)


def builder(tmp_path: Path, backbone: CountingBackbone, **kw) -> TableBuilder:
    fields = dict(
        pyramid=PRESETS["tiny"].pyramid, backbone=backbone, backbone_id=backbone_key(backbone),
        lattice=LATTICE, cache=tmp_path, progress=False, dtype=torch.float32, batch=4,
    )  # fmt: skip
    fields.update(kw)
    return TableBuilder(**fields)


def lattice_env(tables: TableBuilder | None, batch_size: int = 4):
    return make_search_env(
        [PANO], batch_size=batch_size, pyramid=PRESETS["tiny"].pyramid, panorama_width=256,
        continuous_start=False, target_fov_deg=(40.0, 40.0), tables=tables,
        action_set=EyeActionSet((30.0,)), elevation_limits_deg=LATTICE.elevation_limits_deg,
    )  # fmt: skip


def test_tables_equal_the_render_and_backbone_path_bit_for_bit(tmp_path: Path) -> None:
    bb = CountingBackbone()
    tb = builder(tmp_path, bb)
    env = lattice_env(tb, batch_size=tb.batch)
    tables = env.base_env.tables
    assert tables is not None and tables.views.dtype == torch.float32
    assert tuple(tables.views.shape) == (LATTICE.gazes, 2, 16, bb.inner.channels)

    # The render path: the same env without tables, its eyes placed on the builder's first
    # batch of lattice gazes (one backbone call on the same crops, as the builder makes).
    render = lattice_env(None, batch_size=tb.batch)
    td = render.reset()
    az, el = torch.meshgrid(LATTICE.azimuths, LATTICE.elevations, indexing="ij")
    gazes = torch.stack((az.reshape(-1), el.reshape(-1)), -1)[: tb.batch]
    rows = torch.arange(tb.batch)
    render.base_env.set_gaze(rows, gazes)
    obs = render.base_env.refresh(td)
    pyramid = obs["pyramid"]
    reference = bb(pyramid.flatten(0, 1)).unflatten(0, pyramid.shape[:2])
    index = LATTICE.gaze_index(torch.zeros(tb.batch, dtype=torch.long), gazes[:, 0], gazes[:, 1])
    assert torch.equal(tables.views[index], reference)

    # Targets: the pooled features of the env's own target views.
    spec = scene_targets(LATTICE)
    k = torch.arange(tb.batch)
    views = render_target_views(
        render.base_env.textures, torch.zeros(tb.batch, dtype=torch.long), spec.angles[k],
        spec.fov_deg[k], PRESETS["tiny"].pyramid.resolution,
    )  # fmt: skip
    assert torch.equal(tables.targets[k], bb(views).mean(1))
    # Other batch sizes may pick other CPU kernels: equal to float rounding.
    one = bb(pyramid[:1].flatten(0, 1))
    torch.testing.assert_close(tables.views[index[0]], one, atol=1e-4, rtol=1e-4)


def test_float16_tables_are_the_float32_reference_rounded(tmp_path: Path) -> None:
    bb = CountingBackbone()
    full = builder(tmp_path, bb).build(
        lattice_env(None).base_env.textures, [scene_targets(LATTICE)]
    )
    half = builder(tmp_path, bb, dtype=torch.float16).build(
        lattice_env(None).base_env.textures, [scene_targets(LATTICE)]
    )
    assert half.views.dtype == torch.float16
    assert torch.equal(half.views, full.views.half())
    assert torch.equal(half.targets, full.targets.half())


def test_cache_hits_and_every_key_invalidates_it(tmp_path: Path) -> None:
    textures = lattice_env(None).base_env.textures
    targets = [scene_targets(LATTICE)]
    bb = CountingBackbone()
    first = builder(tmp_path, bb).build(textures, targets)
    built = bb.crops
    assert built > 0 and len(list(tmp_path.glob("*.pt"))) == 1
    again = builder(tmp_path, bb).build(textures, targets)
    assert bb.crops == built  # loaded, not recomputed
    assert torch.equal(first.views, again.views) and torch.equal(first.targets, again.targets)

    other_weights = CountingBackbone(seed=1)
    torch.manual_seed(1)
    for p in other_weights.inner.parameters():
        p.data.add_(torch.randn_like(p) * 0.01)
    changes = {
        "pyramid": dict(pyramid=dataclasses.replace(PRESETS["tiny"].pyramid, fovea_px=400.0)),
        "backbone": dict(backbone_id=backbone_key(other_weights)),
        "lattice": dict(lattice=dataclasses.replace(LATTICE, target_fov_deg=30.0)),
        "dtype": dict(dtype=torch.float16),
    }
    files = {p.name for p in tmp_path.glob("*.pt")}
    for name, change in changes.items():
        before = bb.crops
        builder(tmp_path, bb, **change).build(
            textures, targets if name != "lattice" else [scene_targets(change["lattice"])]
        )
        assert bb.crops > before, f"a change of {name} must rebuild the table"
        new = {p.name for p in tmp_path.glob("*.pt")} - files
        assert len(new) == 1, name
        files |= new
    # A different panorama (its content) is another table too.
    before = bb.crops
    flipped = lattice_env(None).base_env.textures
    flipped.atlas = flipped.atlas.flip(-1).contiguous()
    builder(tmp_path, bb).build(flipped, targets)
    assert bb.crops > before


def test_corrupt_or_stale_cache_is_rebuilt_with_a_warning(tmp_path: Path) -> None:
    textures = lattice_env(None).base_env.textures
    targets = [scene_targets(LATTICE)]
    bb = CountingBackbone()
    good = builder(tmp_path, bb).build(textures, targets)
    (path,) = tmp_path.glob("*.pt")
    path.write_bytes(path.read_bytes()[:100])  # truncated
    with pytest.warns(UserWarning, match=path.name):
        again = builder(tmp_path, bb).build(textures, targets)
    assert torch.equal(again.views, good.views)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rebuilt file loads cleanly
        builder(tmp_path, bb).build(textures, targets)
    state = torch.load(path, weights_only=True)
    state["key"] = "something else"
    torch.save(state, path)
    with pytest.warns(UserWarning, match="stale"):
        builder(tmp_path, bb).build(textures, targets)


def test_a_table_that_does_not_fit_says_how_much_it_needs(tmp_path: Path, monkeypatch) -> None:
    import eyerl.data.lattice as lattice

    monkeypatch.setattr(lattice, "_available_bytes", lambda device: 1000)
    with pytest.raises(TableError, match=r"need \d+\.\d+ GiB"):
        builder(tmp_path, CountingBackbone()).build(
            lattice_env(None).base_env.textures, [scene_targets(LATTICE)]
        )
    assert not list(tmp_path.glob("*"))  # nothing written


def test_lattice_indices() -> None:
    lat = GazeLattice()
    assert len(lat.azimuths) == 36 and len(lat.elevations) == 13 and lat.gazes == 468
    assert len(lat.target_elevations) == 9  # -60 ... 60 in 15 deg: the evaluation's +-15, +-45
    tex = torch.tensor([0, 1, 2])
    az, el = (
        torch.deg2rad(torch.tensor([-180.0, 170.0, 180.0])),
        torch.deg2rad(torch.tensor([-60.0, 0.0, 60.0])),
    )
    idx = lat.gaze_index(tex, az, el)
    assert idx.tolist() == [0, 468 + 35 * 13 + 6, 2 * 468 + 0 * 13 + 12]  # 180 wraps to -180
    t = lat.target_index(
        torch.tensor([0]), torch.deg2rad(torch.tensor([30.0])), torch.deg2rad(torch.tensor([-45.0]))
    )
    assert t.tolist() == [21 * 9 + 1]
    with pytest.raises(ValueError, match="off the"):
        lat.gaze_index(tex[:1], torch.tensor([0.05]), torch.tensor([0.0]))
    with pytest.raises(ValueError, match="step_deg"):
        GazeLattice(step_deg=7.0)
