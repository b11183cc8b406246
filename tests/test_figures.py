"""Figures and videos: what they show is what the episode did (paths on the route, one curve per policy,
controller colours in v_ref order, one video frame per step with its caption), and bad input writes nothing."""

from __future__ import annotations

import colorsys
import csv
import math

import imageio.v2 as imageio
import imageio.v3 as iio
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from PIL import Image

from hctrl_sumo.agents.train import EVAL_COLUMNS
from hctrl_sumo.cli import main
from hctrl_sumo.dataset.scenario import load_scenario
from hctrl_sumo.errors import ConfigError
from hctrl_sumo.eval.figures import (
    VREF_CMAP,
    demo_figures,
    display_name,
    episode_figure,
    read_evaluations,
    snapshot_steps,
    speed_figure,
    training_figure,
    vref_norm,
)
from hctrl_sumo.eval.rollout import rollout_policies
from hctrl_sumo.eval.video import TEXT_BAND_PX, annotated_frames, frame_caption, write_video
from helpers import distance_to_polyline

POLICIES = ("random", "cilqr:0", "cilqr:9")
SEED = 34  # test-split episode 34 of the bundled roundabout: cilqr:9 collides within 12 s


@pytest.fixture(scope="module")
def traces():
    return rollout_policies("roundabout", ",".join(POLICIES), SEED, duration=12.0)


@pytest.fixture(scope="module")
def map_path():
    return load_scenario("roundabout").map_path


def _axes(fig, gid):
    (ax,) = [a for a in fig.axes if a.get_gid() == gid]
    return ax


def _by_gid(ax, gid):
    return [a for a in [*ax.lines, *ax.collections, *ax.patches] if a.get_gid() == gid]


def test_traces_are_the_same_episode_for_every_policy(traces):
    assert [t.policy for t in traces] == list(POLICIES)
    starts = np.array([t.ego[0] for t in traces])
    np.testing.assert_array_equal(starts, np.repeat(starts[:1], len(traces), axis=0))
    for t in traces:
        assert len(t.t) == len(t.ego) == len(t.progress) == len(t.others) == t.steps + 1
        assert np.all(np.diff(t.substeps["t"]) > 0) and t.substeps["t"][-1] == pytest.approx(t.t[-1])
    assert set(traces[1].controllers.tolist()) == {0}  # cilqr:0 is the bank's first controller
    assert traces[2].ended_early and traces[2].outcome == "collision"
    assert not traces[1].ended_early  # cilqr:0 waits at the entry until the time limit


def test_episode_path_is_the_driven_path_and_lies_on_the_route(traces, map_path):
    trace = traces[2]
    fig = episode_figure(trace, map_path)
    ax = _axes(fig, "overview")
    (path,) = _by_gid(ax, "ego_path")
    xy = np.column_stack(path.get_data())
    np.testing.assert_allclose(xy, np.column_stack([trace.substeps["x"], trace.substeps["y"]]))
    assert distance_to_polyline(xy, trace.route.centerline).max() < 2.0
    # The path's pixels in the rendered image are dark (black line or a marker's fill over the light map).
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3]
    legend = ax.get_legend().get_window_extent(canvas.get_renderer())

    def darkest(points):
        """The darkest channel around each point's pixel, for points not under the legend."""
        px = ax.transData.transform(points)
        under = (legend.x0 <= px[:, 0]) & (px[:, 0] <= legend.x1) & (legend.y0 <= px[:, 1]) & (px[:, 1] <= legend.y1)
        px = px[~under]
        rows, cols = np.round(image.shape[0] - px[:, 1]).astype(int), np.round(px[:, 0]).astype(int)
        return np.array([image[r - 1:r + 2, c - 1:c + 2].min() for r, c in zip(rows, cols)])

    route_px = ax.transData.transform(trace.route.centerline)
    metre_px = ax.transData.transform([[1.0, 0.0]])[0, 0] - ax.transData.transform([[0.0, 0.0]])[0, 0]
    assert distance_to_polyline(ax.transData.transform(xy), route_px).max() < 2.0 * metre_px
    on_path = darkest(xy)
    assert len(on_path) > 0.8 * len(xy) and np.all(on_path < 100)
    # A stretch of the route the ego never reached is not dark there: the check above can fail.
    ahead = trace.route.centerline[trace.route.s > trace.arc_length()[-1] + 15.0]
    assert len(ahead) > 10 and np.median(darkest(ahead)) > 100


def test_markers_one_per_step_coloured_in_vref_order(traces, map_path):
    trace = traces[0]  # random switching: several controllers
    fig = episode_figure(trace, map_path)
    FigureCanvasAgg(fig).draw()  # colours are mapped from v_ref when drawn
    (markers,) = _by_gid(_axes(fig, "overview"), "controller_markers")
    np.testing.assert_allclose(markers.get_offsets(), trace.ego[:-1, :2])
    colours = markers.get_facecolors()[:, :3]
    v = trace.chosen_v_refs()
    assert len(colours) == trace.steps and len(set(v.tolist())) >= 3
    hue = {}
    for vi, c in zip(v, colours):
        h = colorsys.rgb_to_hsv(*c)[0]
        assert hue.setdefault(vi, h) == pytest.approx(h)  # one colour per controller
    ordered = [hue[k] for k in sorted(hue)]
    assert all(a < b for a, b in zip(ordered, ordered[1:]))  # red (slow) towards green (fast)
    assert _axes(fig, "colourbar").get_ylabel().startswith("chosen controller's reference speed")


def test_colour_scale_runs_from_dark_red_to_green():
    v_refs = (0, 2, 3, 4, 5, 6, 7, 8, 9)
    colours = VREF_CMAP(vref_norm(v_refs)(np.array(v_refs, dtype=float)))[:, :3]
    hsv = np.array([colorsys.rgb_to_hsv(*c) for c in colours])
    assert np.all(np.diff(hsv[:, 0]) > 0)
    slow, fast = colours[0], colours[-1]
    assert slow[0] > 3 * slow[1] and hsv[0, 2] < 0.5  # dark red
    assert fast[1] > 3 * fast[0] and fast[1] > fast[2]  # green


def test_snapshots_show_every_vehicle_as_a_box(traces, map_path):
    trace = traces[0]
    fig = episode_figure(trace, map_path)
    steps = snapshot_steps(trace)
    assert [label for label, _ in steps] == ["entering", "slowest", "end"]  # not completed in 8 s
    assert steps[0][1] == 0 and steps[2][1] == trace.steps
    assert trace.ego[steps[1][1], 2] == trace.ego[1:-1, 2].min()
    for label, k in steps:
        ax = _axes(fig, f"snapshot_{label}")
        (ego,) = _by_gid(ax, "ego_box")
        np.testing.assert_allclose(ego.get_xy()[:4].mean(axis=0), trace.ego[k, :2], atol=1e-9)
        boxes = _by_gid(ax, "other_box")
        assert len(boxes) == len(trace.others[k])
        centres = np.array([b.get_xy()[:4].mean(axis=0) for b in boxes]).reshape(-1, 2)
        np.testing.assert_allclose(centres, trace.others[k][:, :2].reshape(-1, 2), atol=1e-9)
        x0, x1 = ax.get_xlim()
        assert x0 < trace.ego[k, 0] < x1


def test_speed_figure_one_curve_per_policy_and_a_cross_where_it_ended_early(traces):
    fig = speed_figure(traces)
    ax_s, ax_p = fig.axes
    speed = _by_gid(ax_s, "speed")
    progress = _by_gid(ax_p, "progress")
    assert len(speed) == len(progress) == len(POLICIES)
    legend = [t.get_text() for t in ax_s.get_legend().get_texts()]
    assert [text.split(" (")[0] for text in legend] == list(POLICIES)
    assert f"cilqr:9 ({traces[2].outcome})" in legend
    for line, trace in zip(speed, traces):
        s, v = line.get_data()
        np.testing.assert_allclose(v, trace.substeps["v"])
        assert np.all(np.diff(s) > -0.05) and s[0] == pytest.approx(trace.route.project(trace.ego[0, :2])[0])
    for line, trace in zip(progress, traces):
        t, p = line.get_data()
        np.testing.assert_allclose(p, trace.progress)
        assert t[-1] == pytest.approx(trace.substeps["t"][-1]) and len(t) == trace.steps + 1
    early = [t for t in traces if t.ended_early]
    assert len(early) >= 1
    for ax in (ax_s, ax_p):
        assert len(_by_gid(ax, "end_cross")) == len(early)
    crosses = [line.get_data() for line in _by_gid(ax_p, "end_cross")]
    np.testing.assert_allclose([[x[0], y[0]] for x, y in crosses], [[t.t[-1], t.progress[-1]] for t in early])


def test_display_name_shortens_model_paths():
    assert display_name("hctrl:/data/runs/roundabout/model.zip") == "hctrl:roundabout/model.zip"
    assert display_name("cilqr:3") == "cilqr:3" and display_name("sumo") == "sumo"


def _write_evaluations(path, rows):
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=EVAL_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


EVAL_ROWS = [
    {"timesteps": 200, "episodes": 4, "mean_return": 1.5, "std_return": 0.5, "completion_rate": 0.5,
     "collision_rate": 0.25, "mean_length": 20.0},
    {"timesteps": 100, "episodes": 4, "mean_return": -2.0, "std_return": 1.0, "completion_rate": 0.0,
     "collision_rate": 0.75, "mean_length": 12.0},
]


def test_training_figure_plots_the_evaluation_columns(tmp_path):
    _write_evaluations(tmp_path / "evaluations.csv", EVAL_ROWS)
    data = read_evaluations(tmp_path)
    fig = training_figure(data)
    (ret,) = _by_gid(fig.axes[0], "mean_return")
    (done,) = _by_gid(fig.axes[1], "completion_rate")
    (hit,) = _by_gid(fig.axes[2], "collision_rate")
    np.testing.assert_allclose(ret.get_data()[0], [100, 200])
    np.testing.assert_allclose(ret.get_data()[1], [-2.0, 1.5])
    np.testing.assert_allclose(done.get_data()[1], [0.0, 50.0])
    np.testing.assert_allclose(hit.get_data()[1], [75.0, 25.0])
    assert fig.get_suptitle() == "evaluation during training (4 greedy episodes each)"
    out = tmp_path / "t.png"
    assert main(["plot", "training", str(tmp_path), "--out", str(out)]) == 0
    assert Image.open(out).size[0] > 1000


def test_bad_evaluations_file_names_the_line(tmp_path):
    (tmp_path / "evaluations.csv").write_text("timesteps,mean_return,completion_rate,collision_rate\n10,x,0,0\n")
    with pytest.raises(ConfigError, match=r"evaluations\.csv:2: not a number"):
        read_evaluations(tmp_path)
    (tmp_path / "evaluations.csv").write_text("timesteps,mean_return\n10,1\n")
    with pytest.raises(ConfigError, match="missing column 'completion_rate'"):
        read_evaluations(tmp_path)


def test_render_gif_one_frame_per_step_with_caption(tmp_path, capsys):
    out = tmp_path / "ep.gif"
    assert main(["render", "--scenario", "roundabout", "--policy", "random", "--seed", "1", "--duration", "4",
                 "--out", str(out)]) == 0
    message = capsys.readouterr().out
    assert message.startswith(f"{out}: 5 frames, 4 steps")
    frames = iio.imread(out, index=None)
    assert frames.shape[:3] == (5, 600, 600)
    assert frames[0, :TEXT_BAND_PX].mean() < frames[0, TEXT_BAND_PX:].mean() - 20  # the dark caption band
    assert not np.array_equal(frames[0, :TEXT_BAND_PX], frames[1, :TEXT_BAND_PX])  # captions change
    assert list(tmp_path.iterdir()) == [out]


def test_caption_and_mp4(tmp_path):
    (trace,) = rollout_policies("roundabout", ["cilqr:5"], 2, duration=2.0, render=True)
    assert len(trace.frames) == trace.steps + 1 == 3
    annotated = annotated_frames(trace)
    band = np.s_[:TEXT_BAND_PX]
    for raw, text in zip(trace.frames, annotated):
        assert np.abs(raw[band].astype(int) - text[band]).sum() > 0
        np.testing.assert_array_equal(raw[TEXT_BAND_PX + 1:], text[TEXT_BAND_PX + 1:])
    first, second = frame_caption(trace, 0)
    assert "t =  0.0 s" in first and f"v = {trace.ego[0, 2]:4.1f} m/s" in first
    assert second == "chooses cilqr:5 (v_ref 5 m/s)"
    assert frame_caption(trace, trace.steps)[1] == "end: time limit"
    out = write_video(annotated, tmp_path / "ep.mp4", fps=2)
    reader = imageio.get_reader(out)
    assert reader.count_frames() == 3 and reader.get_meta_data()["size"] == (600, 600)
    reader.close()


def test_plot_cli_writes_figures(tmp_path, capsys):
    episode, speed = tmp_path / "e.png", tmp_path / "s.png"
    assert main(["plot", "episode", "--scenario", "roundabout", "--policy", "cilqr:4", "--seed", "3",
                 "--duration", "2", "--out", str(episode)]) == 0
    assert main(["plot", "speed", "--scenario", "roundabout", "--policies", "cilqr:3,cilqr:9", "--seed", "3",
                 "--duration", "2", "--out", str(speed)]) == 0
    assert capsys.readouterr().out.split() == [str(episode), str(speed)]
    assert Image.open(episode).size == (1705, 1155)
    assert Image.open(speed).size[0] > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.png", "s.png"]


def test_demo_figures_one_of_each(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    _write_evaluations(run / "evaluations.csv", EVAL_ROWS)
    written = demo_figures(tmp_path / "figs", "roundabout", "cilqr:6,cilqr:2", 4, training_dir=run, duration=2.0)
    assert sorted(written) == ["episode", "speed", "training"]
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == ["episode.png", "speed.png", "training.png"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["plot", "episode", "--scenario", "nowhere", "--policy", "random"], "unknown scenario 'nowhere'"),
        (["plot", "episode", "--scenario", "roundabout", "--policy", "fast"], "unknown policy 'fast'"),
        (["plot", "speed", "--scenario", "roundabout", "--policies", "cilqr:3,cilqr:11"],
         "no controller with v_ref 11 m/s"),
        (["plot", "speed", "--scenario", "roundabout", "--policies", "hctrl:missing.zip"],
         "missing.zip: model file not found"),
        (["render", "--scenario", "roundabout", "--policy", "random"], "video output must end with .gif or .mp4"),
        (["plot", "training", "NORUN"], "training run folder not found"),
        (["plot", "training", "EMPTY"], "evaluations.csv: not found"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, argv, message):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (tmp_path / "EMPTY").mkdir()
    argv = [str(tmp_path / a) if a in ("NORUN", "EMPTY") else a for a in argv]
    suffix = ".avi" if argv[0] == "render" else ".png"
    assert main([*argv, "--out", str(out_dir / f"x{suffix}")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hctrl: error: ") and message in err and err.count("\n") == 1
    assert list(out_dir.iterdir()) == []


def test_real_roundabout_episode_figure(interaction_dir, tmp_path):
    (trace,) = rollout_policies("DR_USA_Roundabout_SR", ["cilqr:5"], 0, dataset_dir=interaction_dir, duration=3.0)
    fig = episode_figure(trace, interaction_dir / "maps" / "DR_USA_Roundabout_SR.osm")
    ax = _axes(fig, "overview")
    (path,) = _by_gid(ax, "ego_path")
    xy = np.column_stack(path.get_data())
    assert len(xy) == len(trace.substeps["x"]) and distance_to_polyline(xy, trace.route.centerline).max() < 2.0
    assert len(_by_gid(ax, "map")) > 50 and math.isfinite(trace.total_reward)
