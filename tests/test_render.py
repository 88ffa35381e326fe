"""Render primitives: picture size, walls and doorways drawn, overlays, atomic save."""

from __future__ import annotations

import math
from pathlib import Path

import cairo
import numpy as np
import pytest

from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.params import MapParams, RobotParams
from mikes.records import Scan
from mikes.render import MapView, render_map

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "maps" / "lab_small.svg"


@pytest.fixture(scope="module")
def small():
    return load_map(FIXTURE, MapParams(), RobotParams())


def pixels(view: MapView) -> np.ndarray:
    """(H, W, 4) uint8 array B, G, R, A of the view's surface."""
    view.surface.flush()
    data = np.frombuffer(view.surface.get_data(), dtype=np.uint8)
    stride = view.surface.get_stride()
    return data.reshape(view.height_px, stride)[:, : view.width_px * 4].reshape(
        view.height_px, view.width_px, 4)


def rgb_at(view: MapView, x_mm: float, y_mm: float) -> tuple[int, int, int]:
    px, py = view.to_px(x_mm, y_mm)
    b, g, r, _ = pixels(view)[int(py), int(px)]
    return int(r), int(g), int(b)


def test_png_size_and_walls_drawn(small, tmp_path):
    view = render_map(small, scale_px_per_m=20)
    out = view.save_png(tmp_path / "map.png")
    png = cairo.ImageSurface.create_from_png(str(out))
    assert (png.get_width(), png.get_height()) == (view.width_px, view.height_px)
    # The map is 10 m × 8 m at 20 px/m, inside margins and the header/footer bands.
    assert view.width_px >= 200 + 2 * view.margin_px
    assert view.height_px == 160 + 2 * view.margin_px + view.header_px + view.footer_px
    # A wall (the east wall x = 10 m) is black, the corridor white, a doorway orange.
    assert rgb_at(view, 10000, 1000) == (0, 0, 0)
    assert rgb_at(view, 8500, 1000) == (255, 255, 255)
    r, g, b = rgb_at(view, small.door("wc").mid_mm[0] + 100, small.door("wc").mid_mm[1])
    assert r > 150 and g < 150 and b < 80
    dark = (pixels(view)[..., :3].max(axis=2) < 60).sum()
    assert dark > 500  # walls, labels, arrow, scale bar


def test_world_pixel_transform_round_trips(small):
    view = MapView.for_map(small, scale_px_per_m=25)
    px, py = view.to_px(np.array([0.0, 10000.0]), np.array([0.0, 8000.0]))
    assert px[1] - px[0] == pytest.approx(250) and py[0] - py[1] == pytest.approx(200)
    x, y = view.to_world(px, py)
    assert np.allclose(x, [0, 10000]) and np.allclose(y, [0, 8000])


def test_overlays_change_pixels(small, tmp_path):
    view = MapView.for_map(small, 20, title="overlays")
    view.draw_map(small, grid=True)
    before = pixels(view).copy()
    rng = np.random.default_rng(4)
    pts = small.sample_free(300, rng)
    view.draw_points(pts, weights=rng.random(300), label="particles")
    view.draw_path(np.array([[1000, 1000], [9000, 1000], [9000, 7000]]), label="plan")
    pose = Pose(1500.0, 4000.0, math.pi / 2)
    view.draw_pose(pose, label="estimate")
    scan = Scan(0.0, np.arange(0, 360, 10.0), np.full(36, 1200.0),
                np.full(36, 47, dtype=np.uint8), np.ones(36, dtype=bool))
    view.draw_rays(pose, scan, label="lidar")
    view.finish()
    after = pixels(view)
    assert (after != before).any(axis=2).sum() > 1000
    r, g, b = rgb_at(view, 5000, 1000)  # on the drawn path
    assert g > r and g > b
    path = view.save_png(tmp_path / "o.png")
    assert path.read_bytes()[:4] == b"\x89PNG"
    assert view.png_bytes()[:4] == b"\x89PNG"


def test_save_png_replaces_atomically(small, tmp_path):
    target = tmp_path / "map.png"
    target.write_bytes(b"old")
    render_map(small, 10).save_png(target)
    assert target.read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png"]


def test_from_background_copies_pixels_and_legend(small):
    base = MapView.for_map(small, 20)
    base.draw_map(small)
    frame = MapView.from_background(base)
    assert (frame.width_px, frame.height_px) == (base.width_px, base.height_px)
    assert np.array_equal(pixels(frame), pixels(base))
    assert [e[0] for e in frame.legend_items] == [e[0] for e in base.legend_items]
    frame.draw_pose(Pose(5000.0, 1000.0, 0.0), label="estimate")
    assert "estimate" not in [e[0] for e in base.legend_items]


def test_a_reused_frame_starts_from_the_background_alone(small):
    base = MapView.for_map(small, 20)
    base.draw_map(small)
    frame = MapView.from_background(base)
    frame.draw_pose(Pose(5000.0, 1000.0, 0.0), label="estimate")
    frame.legend_positions["estimate"] = (1.0, 2.0)
    assert not np.array_equal(pixels(frame), pixels(base))
    again = MapView.from_background(base, reuse=frame)
    assert again is frame  # the same surface, drawn over
    assert np.array_equal(pixels(again), pixels(base))
    assert [e[0] for e in again.legend_items] == [e[0] for e in base.legend_items]
    assert again.legend_positions == {}
    other = MapView.for_map(small, 10)  # another layout: not reused
    assert MapView.from_background(base, reuse=other) is not other


def test_trajectory_png_without_a_map(tmp_path):
    from mikes.render import draw_trajectory_png

    t = np.linspace(0.0, 3.0, 31)
    xy = np.column_stack([np.sin(t) * 100.0, t * 30.0 - 50.0])  # negative coordinates too
    path = draw_trajectory_png(xy, tmp_path / "traj.png", title="30 ticks")
    png = cairo.ImageSurface.create_from_png(str(path))
    assert png.get_width() > 300 and png.get_height() > 300


def _argb(surface: cairo.ImageSurface) -> np.ndarray:
    surface.flush()
    w, h, stride = surface.get_width(), surface.get_height(), surface.get_stride()
    return np.ndarray((h, stride // 4), dtype=np.dtype("=u4"), buffer=surface.get_data())[:, :w]


def test_fast_png_decodes_to_the_same_pixels(small):
    """The live pictures' encoder: an opaque picture comes back from libpng pixel for pixel."""
    import io

    from mikes.render.png import encode_png

    view = render_map(small, 20)
    view.draw_points(small.sample_free(300, np.random.default_rng(5)), label="particles")
    data = view.png_bytes()
    back = cairo.ImageSurface.create_from_png(io.BytesIO(data))
    assert (back.get_width(), back.get_height()) == (view.width_px, view.height_px)
    np.testing.assert_array_equal(_argb(back) & 0xFFFFFF, _argb(view.surface) & 0xFFFFFF)
    # a surface with transparency keeps its alpha (Cairo's own writer)
    clear = cairo.ImageSurface(cairo.FORMAT_ARGB32, 30, 20)
    ctx = cairo.Context(clear)
    ctx.set_source_rgba(0.2, 0.4, 0.6, 0.5)
    ctx.rectangle(5, 5, 10, 10)
    ctx.fill()
    back = cairo.ImageSurface.create_from_png(io.BytesIO(encode_png(clear)))
    np.testing.assert_array_equal(_argb(back) >> 24, _argb(clear) >> 24)
    assert int((_argb(back) >> 24).max()) > 0 and int((_argb(back) >> 24).min()) == 0


def test_band_encoder_reuses_unchanged_rows_and_decodes_to_the_same_pixels(small):
    """The live map's encoder: frame after frame libpng reads back exactly the surface, only the
    bands of rows that changed are compressed again, and transparency still goes to Cairo."""
    import io
    import zlib

    from mikes.render.png import PngEncoder, adler32_combine

    a, b = b"walls and doors" * 50, b"\x00\xff" * 777
    assert adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b)) == zlib.adler32(a + b)
    enc = PngEncoder(band_rows=16)
    view = render_map(small, 20)
    frames = []
    for k in range(3):
        view.ctx.set_source_rgb(0.1 * k, 0.5, 0.2)
        view.ctx.rectangle(10 + 5 * k, 40, 8, 8)  # rows 40..47: within band 2 (32..47)
        view.ctx.fill()
        frames.append(enc.encode(view.surface))
        back = cairo.ImageSurface.create_from_png(io.BytesIO(frames[-1]))
        np.testing.assert_array_equal(_argb(back) & 0xFFFFFF, _argb(view.surface) & 0xFFFFFF)
    bands = -(-view.height_px // 16)
    assert (enc.last_recompressed, enc.last_reused) == (1, bands - 1)
    assert enc.encode(view.surface) == frames[-1]  # nothing changed: the same bytes
    assert enc.last_recompressed == 0
    clear = cairo.ImageSurface(cairo.FORMAT_ARGB32, view.width_px, view.height_px)
    back = cairo.ImageSurface.create_from_png(io.BytesIO(enc.encode(clear)))
    assert int((_argb(back) >> 24).max()) == 0  # transparent, as drawn
