"""Scene pictures: each source's real sample and a split drawn, not blank, the view covering every track."""

from __future__ import annotations

import numpy as np
import pytest
from sample_data import sample_path

from rmpdata.cli import main
from rmpdata.converters import convert
from rmpdata.masking import mask_dataset
from rmpdata.show import load_scene, save_scene, scene

pytest.importorskip("matplotlib")

SAMPLES = {
    "womd": ("womd/motion_data_one_scenario.tfrecord", "637f20cafde22ff8"),
    "av2": ("av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151", "0a1e6f0a-1817-4a98-b02e-db8c9327d151"),
    "av1": ("av1/1.csv", "1"),
}


@pytest.fixture(scope="module")
def converted(shared_data, tmp_path_factory):
    root = tmp_path_factory.mktemp("show")
    out = {}
    for source, (relative, _) in SAMPLES.items():
        convert(source, [str(sample_path(shared_data, relative))], str(root / source))
        out[source] = root / source
    return out


def pixels(figure) -> np.ndarray:
    figure.canvas.draw()
    return np.asarray(figure.canvas.buffer_rgba())[..., :3]


def assert_drawn(figure, data) -> None:
    ax = figure.axes[0]
    ax.get_legend().remove()  # the legend alone must not pass for a drawing
    image = pixels(figure)
    box = ax.get_window_extent()
    height = image.shape[0]
    inside = image[int(height - box.y1) + 3 : int(height - box.y0) - 3, int(box.x0) + 3 : int(box.x1) - 3]
    ink = (inside < 235).any(axis=2).mean()  # inside the axes: no ticks or labels counted
    assert ink > 0.003, f"picture nearly blank ({ink:.3%} of the plot area drawn)"
    assert len(np.unique(inside.reshape(-1, 3), axis=0)) > 20  # tracks, boxes, map: many colours
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    xmin, xmax, ymin, ymax = data.extent()
    assert x0 <= xmin and x1 >= xmax and y0 <= ymin and y1 >= ymax
    # every valid track position is inside the view, not just the targets
    points = data.xy.reshape(-1, 2)
    points = points[np.isfinite(points).all(axis=1)]
    assert ((points[:, 0] >= x0) & (points[:, 0] <= x1) & (points[:, 1] >= y0) & (points[:, 1] <= y1)).all()


@pytest.mark.parametrize("source", list(SAMPLES))
def test_real_sample_scene(converted, source):
    scenario_id = SAMPLES[source][1]
    data = load_scene(converted[source], scenario_id)
    assert data.is_target.any() and len(data.track_ids) > 1
    if source != "av1":  # AV1 has no public city maps
        assert data.map_lines
    if source == "womd":
        assert {kind for kind, _ in data.map_lines} >= {"lane_center", "road_edge", "crosswalk", "stop_sign"}
        assert len(data.signal_xy) > 0
    assert_drawn(scene(converted[source], scenario_id), data)


def test_split_scene_shows_the_corruption(converted, tmp_path):
    split = tmp_path / "split"
    mask_dataset(converted["womd"], split, preset="rmp70", seed=0)
    data = load_scene(split, "637f20cafde22ff8")
    assert data.observed_xy is not None
    history = slice(0, data.current_step + 1)
    dropped = np.isnan(data.observed_xy[:, history, 0]) & np.isfinite(data.xy[:, history, 0])
    assert dropped.sum() > 0  # what the corruption removed is there to draw
    assert_drawn(scene(split, "637f20cafde22ff8"), data)
    # the same through --split beside the dataset
    assert load_scene(converted["womd"], "637f20cafde22ff8", split=split).observed_xy is not None


def test_cli_png_gif_html_and_predictions(converted, tmp_path, capsys):
    from rmpdata.baselines import predict_dataset
    from rmpdata.metrics.predictions import write_predictions

    ds = converted["av1"]
    write_predictions(predict_dataset(ds, stride=1), tmp_path / "p.parquet")
    png = tmp_path / "scene.png"
    assert (
        main(
            ["show", str(ds), "--scenario", "1", "-o", str(png), "--predictions", str(tmp_path / "p.parquet")]
        )
        == 0
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = load_scene(ds, "1", predictions=tmp_path / "p.parquet")
    assert len(data.predictions) == 1 and data.predictions[0][1].shape[0] == 6
    gif = save_scene(ds, "1", tmp_path / "scene.gif", max_frames=4)
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    html = save_scene(ds, "1", tmp_path / "scene.html", max_frames=4).read_text()
    assert (
        html.count("data:image/png;base64") >= 4 and "http" not in html.split("<body>")[1].split("base64")[0]
    )
    assert main(["show", str(ds), "--scenario", "nope", "-o", str(tmp_path / "x.png")]) == 1
    assert "no scenario 'nope'" in capsys.readouterr().err
    assert main(["show", str(ds), "--list"]) == 0
    assert capsys.readouterr().out.split() == ["1"]
