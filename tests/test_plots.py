"""Scene figures (the paper's Fig. 4): a valid PNG that shows the history, the truth, the modes and the lanes."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from ust_bench.bench.plots import plot_scene

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _scene() -> dict[str, object]:
    """A vehicle approaching a right turn at 8 m/s, in city metres far from 0 (as Argoverse)."""
    origin = np.array([2650.0, 1140.0])
    t = np.arange(1, 31) * 0.1
    history = origin + np.stack([np.linspace(-15.2, 0.0, 20), np.zeros(20)], axis=1)  # [Th, 2]
    phi = np.clip(8.0 * t / 12.0, 0.0, np.pi / 2)
    future = origin + 12.0 * np.stack([np.sin(phi), np.cos(phi) - 1.0], axis=1)  # [Tf, 2] right turn, R = 12 m
    straight = origin + np.stack([8.0 * t, np.zeros(30)], axis=1)
    predictions = np.stack([future + 0.4, straight, straight * 0.999 + origin * 0.001, future - 0.8])  # [K, Tf, 2]
    arc = origin + 12.0 * np.stack(
        [np.sin(np.linspace(0, np.pi / 2, 10)), np.cos(np.linspace(0, np.pi / 2, 10)) - 1], 1
    )
    lanes = [
        np.concatenate([origin + np.array([[-30.0, 0.0]]), arc, arc[-1:] + np.array([[0.0, -20.0]])]),
        origin + np.array([[-30.0, 0.0], [40.0, 0.0]]),
    ]
    neighbours = [origin + np.stack([np.linspace(-30, -10, 50), np.full(50, 3.5)], 1)]
    return {
        "history": history,
        "future": future,
        "predictions": predictions,
        "probs": np.array([0.55, 0.25, 0.05, 0.15]),
        "lanes": lanes,
        "neighbours": neighbours,
    }


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _colour_pixels(img: np.ndarray, rgb: tuple[int, int, int], tol: float = 0.12) -> int:
    target = np.array(rgb) / 255.0
    return int((np.abs(img[..., :3] - target) < tol).all(axis=-1).sum())


def test_writes_a_png_that_shows_every_layer(tmp_path: Path) -> None:
    out = plot_scene(tmp_path / "figs" / "scene.png", title="sequence 1", **_scene())
    assert out == tmp_path / "figs" / "scene.png"
    assert sorted(p.name for p in out.parent.iterdir()) == ["scene.png"]  # no temporary file left
    assert _png_size(out) == (960, 960)  # 6.4 in at 150 dpi, square
    assert 20_000 < out.stat().st_size < 1_000_000
    img = imread(out)  # [H, W, 4] float in [0, 1]
    assert _colour_pixels(img, (0x1F, 0x4E, 0x9C)) > 300  # history, blue
    assert _colour_pixels(img, (0xD6, 0x27, 0x28)) > 300  # ground truth, red
    assert _colour_pixels(img, (0x2C, 0xA0, 0x2C)) > 300  # the most likely prediction, green


def test_the_most_likely_mode_is_drawn_boldest(tmp_path: Path) -> None:
    """Swapping the probabilities of two modes changes the picture (line weights follow probabilities)."""
    scene = _scene()
    a = imread(plot_scene(tmp_path / "a.png", **scene))
    scene["probs"] = np.array([0.05, 0.25, 0.55, 0.15])
    b = imread(plot_scene(tmp_path / "b.png", **scene))
    assert _colour_pixels(a, (0x2C, 0xA0, 0x2C)) != _colour_pixels(b, (0x2C, 0xA0, 0x2C))


def test_optional_parts(tmp_path: Path) -> None:
    scene = _scene()
    scene.update(future=None, probs=None, neighbours=None, lanes=[])
    out = plot_scene(tmp_path / "test_split.png", **scene)
    img = imread(out)
    assert _colour_pixels(img, (0xD6, 0x27, 0x28)) < 20  # no ground truth drawn
    assert _colour_pixels(img, (0x2C, 0xA0, 0x2C)) > 100


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"history": np.zeros((20, 3))}, "history must be"),
        ({"predictions": np.zeros((30, 2))}, "predictions must be"),
        ({"future": np.zeros((29, 2))}, "future must have 30 steps"),
        ({"probs": np.array([0.5, 0.5])}, r"probs must be \[K\]"),
        ({"probs": np.array([0.5, -0.1, 0.3, 0.3])}, "non-negative"),
        ({"lanes": [np.zeros((4, 3))]}, r"lanes\[0\] must be"),
        ({"history": np.full((20, 2), np.nan)}, "no finite position"),
    ],
)
def test_bad_shapes_raise(tmp_path: Path, change: dict[str, object], message: str) -> None:
    scene = _scene() | change
    with pytest.raises(ValueError, match=message):
        plot_scene(tmp_path / "bad.png", **scene)
    assert not (tmp_path / "bad.png").exists()


def test_context_points_are_drawn(tmp_path: Path) -> None:
    scene = _scene() | {"neighbours": None, "lanes": []}
    origin = np.array([2650.0, 1140.0])
    rng = np.random.default_rng(0)
    ctx = origin + rng.uniform([-25.0, 4.0], [-5.0, 12.0], size=(60, 2))  # [N, 2] away from every track
    bare = imread(plot_scene(tmp_path / "bare.png", **scene))
    shown = imread(plot_scene(tmp_path / "ctx.png", context=ctx, **scene))
    grey = (0xBD, 0xBD, 0xBD)
    assert _colour_pixels(shown, grey, tol=0.04) > _colour_pixels(bare, grey, tol=0.04) + 200
    with pytest.raises(ValueError, match="context must be"):
        plot_scene(tmp_path / "bad.png", context=np.zeros((3, 3)), **scene)


def test_turning_sequences_ranks_by_the_turn_and_skips_parked_and_partial_targets() -> None:
    import pyarrow as pa

    from ust_bench.bench.plots import turning_sequences

    hist = np.stack([np.linspace(-19.0, 0.0, 20), np.zeros(20)], axis=1)[None].repeat(4, 0)  # [4, 20, 2] east, 1 m/step
    t = np.arange(1, 31, dtype=np.float64)
    fut = np.stack([np.stack([t, np.zeros(30)], 1)] * 4)  # [4, 30, 2] straight on
    for i, quarter in ((1, 1.0), (2, 0.5)):  # a 90 degree left turn, and a gentler 45 degree one, at 10 m/s
        radius = 30.0 / (quarter * np.pi / 2)  # 30 m of arc
        phi = t / radius  # [30]
        fut[i] = radius * np.stack([np.sin(phi), 1.0 - np.cos(phi)], 1)
    fut_mask = np.ones((4, 30), bool)
    fut[3], fut_mask[3, -1] = fut[1], False  # turns too, but its future is not whole
    meta = pa.table({"recording": ["straight", "sharp", "gentle", "partial"]})
    assert turning_sequences(meta, hist, fut, fut_mask, 2) == ["sharp", "gentle"]
    parked = fut.copy()
    parked[1] *= 0.3  # the sharp turn, within 10 m: not moving enough to show a turn
    assert turning_sequences(meta, hist, parked, fut_mask, 1) == ["gentle"]
    jump = fut.copy()
    jump[0, -1] += [0.0, 8.0]  # straight on, then 8 m sideways in 0.1 s: a glitch, no turn
    assert turning_sequences(meta, hist, fut, fut_mask, 3)[2] == "straight"
    assert "straight" not in turning_sequences(meta, hist, jump, fut_mask, 3)
