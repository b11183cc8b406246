"""``hctrl benchmark`` on a dataset folder laid out from the bundled maps and recordings (cut short): a map with one
recording (the time split), one with two (leave-one-recording-out), one whose map cannot be converted and one whose
recording is too short for an episode. The report opened in a real headless browser (Debian's chromium); a killed
benchmark resumed to the same bytes; the same benchmark on a two-node loopback Ray cluster, the same bytes again.
"""

from __future__ import annotations

import csv
import html
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from hctrl_sumo.cli import main
from ray_cluster import REPO, LoopbackCluster, child_env

FRAMES = 400
"""Frames kept of each bundled recording: 40 s, room for 3 s episodes in the time split's last 30 %."""
MAPS = {"hctrl_roundabout": ("roundabout", (0,)), "hctrl_intersection": ("intersection", (0, 1))}
BROKEN, SHORT = "broken_map", "short_recording"
POLICIES = "cilqr:3,cilqr:9"
COMPARED = ("benchmark.md", "benchmark.csv", "benchmark.json", "index.html")
HCTRL = "import sys; from hctrl_sumo.cli import main; sys.exit(main(sys.argv[1:]))"


def _cut(src: Path, dst: Path, frames: int) -> None:
    lines = src.read_text().splitlines(keepends=True)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(lines[0] + "".join(ln for ln in lines[1:] if int(ln.split(",")[1]) <= frames))


def make_dataset(root: Path, broken: bool = True) -> Path:
    """The bundled scenarios in the INTERACTION layout, each recording cut to :data:`FRAMES` frames; with
    ``broken``, also a map that is not a map and a copy of the roundabout with a recording of 20 frames."""
    for name, (scenario, numbers) in MAPS.items():
        (root / "maps").mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / "maps" / f"{name}.osm", root / "maps" / f"{name}.osm")
        for k in numbers:
            track = f"vehicle_tracks_{k:03d}.csv"
            _cut(REPO / "scenarios" / scenario / track, root / "recorded_trackfiles" / name / track, FRAMES)
    if broken:
        (root / "maps" / f"{BROKEN}.osm").write_text("<osm>not a map\n")
        shutil.copy(REPO / "maps" / "hctrl_roundabout.osm", root / "maps" / f"{SHORT}.osm")
        for name in (BROKEN, SHORT):
            _cut(REPO / "scenarios" / "roundabout" / "vehicle_tracks_000.csv",
                 root / "recorded_trackfiles" / name / "vehicle_tracks_000.csv", 20)
    return root


def command(dataset: Path, out: Path, config: Path, *extra: str) -> list[str]:
    return ["benchmark", "--dataset-dir", str(dataset), "--out", str(out), "--policies", POLICIES, "--episodes", "1",
            "--agents", "replay", "--env-config", str(config), "--no-progress", *extra]


def compared(out: Path) -> dict[str, bytes]:
    """The files the same command must write byte for byte: the summary, the report, the figures, every
    evaluation's results and journals, the fidelity reports (not the converted network: netconvert dates it)."""
    files = [out / f for f in COMPARED]
    files += [p for p in sorted((out / "maps").rglob("*")) if p.is_file() and "network" not in p.parts]
    return {str(p.relative_to(out)): p.read_bytes() for p in files}


@pytest.fixture(scope="module")
def short_episodes(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "short.toml"
    path.write_text("duration = 3.0\n")
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("dataset"))


@pytest.fixture(scope="module")
def benchmark(dataset, short_episodes, tmp_path_factory):
    """One benchmark run through the CLI with --json: (exit status, stdout object, stderr, out folder)."""
    out = tmp_path_factory.mktemp("bench") / "out"
    proc = subprocess.run([sys.executable, "-c", HCTRL, *command(dataset, out, short_episodes, "--jobs", "2",
                                                                  "--json")],
                          capture_output=True, text=True, env=child_env(), cwd=REPO, timeout=900)
    return proc.returncode, json.loads(proc.stdout), proc.stderr, out


def test_every_map_is_a_row_and_a_failed_map_is_its_cause(benchmark):
    rc, summary, stderr, out = benchmark
    assert rc == 2
    assert stderr.startswith("hctrl: error: 2 of 4 maps failed: broken_map: ") and stderr.count("\n") == 1
    assert summary["failed"] == [BROKEN, SHORT]
    maps = summary["maps"]
    assert f"{BROKEN}.osm" in maps[BROKEN]["error"]
    assert "leave no start frame" in maps[SHORT]["error"]
    assert json.loads((out / "benchmark.json").read_text()) == summary
    rows = list(csv.DictReader(io.StringIO((out / "benchmark.csv").read_text())))
    assert [(r["map"], r["status"], r["policy"]) for r in rows] == [
        (BROKEN, "failed", ""), ("hctrl_intersection", "ok", "cilqr:3"), ("hctrl_intersection", "ok", "cilqr:9"),
        ("hctrl_roundabout", "ok", "cilqr:3"), ("hctrl_roundabout", "ok", "cilqr:9"), (SHORT, "failed", "")]
    assert rows[0]["error"] == maps[BROKEN]["error"]
    markdown = (out / "benchmark.md").read_text()
    assert f"| {SHORT} | - | - | failed: {maps[SHORT]['error']} |" in markdown


def test_folds_where_two_recordings_and_the_time_split_where_one(benchmark):
    _, summary, _, out = benchmark
    inter, ring = summary["maps"]["hctrl_intersection"], summary["maps"]["hctrl_roundabout"]
    assert [(e["split"], e["test"]) for e in inter["evaluations"]["replay"]] == [("fold-000", "000"),
                                                                                ("fold-001", "001")]
    assert [(e["split"], e["test"]) for e in ring["evaluations"]["replay"]] == [("time-split", "000")]
    for e in inter["evaluations"]["replay"]:
        results = json.loads((out / e["dir"] / "results.json").read_text())
        assert results["fold"] == e["fold"] and results["agents"] == "replay"
    # the intersection's two folds pooled: one episode each, paired against its best single controller
    s = inter["summary"]["replay"]
    assert {n: r["episodes"] for n, r in s["policies"].items()} == {"cilqr:3": 2, "cilqr:9": 2}
    best = max(s["policies"], key=lambda n: s["policies"][n]["avg_return"])
    assert s["reference"] == best and s["policies"][best]["return_diff"] == 0.0
    assert s["oracle"]["episodes"] == 2 and s["oracle"]["mean_diff"] >= 0.0
    score = summary["score"]["replay"]
    for n in ("cilqr:3", "cilqr:9"):
        per_map = [summary["maps"][m]["summary"]["replay"]["policies"][n] for m in MAPS]
        assert score[n]["maps"] == 2
        assert score[n]["return_diff"] == pytest.approx(sum(r["return_diff"] for r in per_map) / 2)
        assert score[n]["clean_completion_rate"] == pytest.approx(
            sum(r["clean_completion_rate"] for r in per_map) / 2)
    assert "mean over maps" in summary["score_method"]


def test_conversion_and_fidelity_per_recording(benchmark):
    _, summary, _, _ = benchmark
    for name, (_, numbers) in MAPS.items():
        entry = summary["maps"][name]
        assert entry["conversion"]["lanelets_mapped"] == entry["conversion"]["lanelets"]
        assert entry["conversion"]["map"] == f"{name}.osm" and "seconds" not in entry["conversion"]
        assert list(entry["fidelity"]) == [f"{k:03d}" for k in numbers]
        for f in entry["fidelity"].values():
            assert f["replay"]["missing_vehicle_frames"] == 0 and f["replay"]["position_error_m"]["max"] < 0.05
            assert f["reactive"]["vehicles"] > 0 and 0.5 < f["reactive"]["travel_time_ratio"]["median"] < 2.0
            assert "teleports" in f["reactive"] and "sim_steps_per_s" not in f["replay"]


# --- the report in a real browser ----------------------------------------------------------------------------

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--no-first-run", "--disable-sync")
# Installed before the report's own script: console errors and failed loads (images, scripts) are recorded
WATCH = """<script>window.__errors = [];
(function () { var error = console.error;
  console.error = function () { window.__errors.push(Array.prototype.join.call(arguments, " ")); error.apply(console, arguments); };
  window.addEventListener("error", function (e) { window.__errors.push("error: " + (e.message || (e.target && (e.target.src || e.target.href)))); }, true);
})();</script>"""
# After the page has loaded: every image's size, and the summary table's rows before and after a click on a header
PROBE = """<script>window.addEventListener("load", function () {
  var table = document.getElementById("summary"), header = table.querySelectorAll("th.sort")[%d];
  function rows() { return Array.prototype.map.call(table.tBodies[0].rows, function (r) {
    return Array.prototype.map.call(r.cells, function (c) { return c.textContent; }); }); }
  var before = rows(); header.click(); var after = rows();
  var images = Array.prototype.map.call(document.images, function (i) {
    return {src: i.getAttribute("src"), width: i.naturalWidth}; });
  var pre = document.createElement("pre"); pre.id = "probe";
  pre.textContent = JSON.stringify({errors: window.__errors, images: images, before: before, after: after,
                                    header: header.textContent});
  document.body.appendChild(pre);
});</script>"""
RETURN_COLUMN = 3


def chromium(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium)")
    profile = tempfile.mkdtemp(prefix="chromium-")
    try:
        return subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                              text=True, timeout=120)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def _number(cell: str) -> float:
    m = re.match(r"-?\d+(\.\d+)?", cell.strip())
    return float(m.group()) if m else float("inf")


def test_the_report_renders_without_error_every_image_loads_and_a_column_sorts(benchmark):
    _, _, _, out = benchmark
    page = (out / "index.html").read_text()
    assert "http://" not in page and "https://" not in page  # nothing fetched from a network
    probe = out / "probe.html"  # beside the report, so that its figures' relative paths resolve the same way
    probe.write_text(page.replace("<head>", "<head>" + WATCH, 1).replace("</body>", PROBE % RETURN_COLUMN + "</body>"))
    proc = chromium("--virtual-time-budget=20000", "--dump-dom", probe.as_uri())
    found = re.search(r'<pre id="probe">(.*?)</pre>', proc.stdout, re.S)
    assert found, proc.stderr[-2000:]
    result = json.loads(html.unescape(found.group(1)))
    assert result["errors"] == []
    names = [i["src"] for i in result["images"]]
    # per map that ran: its map, its fidelity and one episode figure per policy
    assert len(names) == len(MAPS) * (2 + len(POLICIES.split(","))) and len(set(names)) == len(names)
    assert all(i["width"] > 0 for i in result["images"]), result["images"]
    assert result["header"].startswith("Return")
    returns = [_number(r[RETURN_COLUMN]) for r in result["after"]]
    assert result["after"] != result["before"] and sorted(result["before"]) == sorted(result["after"])
    assert returns == sorted(returns)
    shot = out / "screenshot.png"
    chromium("--window-size=1400,1800", f"--screenshot={shot}", (out / "index.html").as_uri())
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- resume and the same bytes ---------------------------------------------------------------------------------


def _journal_lines(out: Path) -> int:
    return sum(len(p.read_text().splitlines()) - 1 for p in out.rglob("episodes/*.jsonl"))


def test_a_killed_benchmark_resumes_to_the_same_bytes(benchmark, dataset, short_episodes, tmp_path):
    _, _, _, reference = benchmark
    out = tmp_path / "out"
    args = command(dataset, out, short_episodes, "--jobs", "2")
    proc = subprocess.Popen([sys.executable, "-c", HCTRL, *args], env=child_env(), cwd=REPO,
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while proc.poll() is None and time.monotonic() < deadline and _journal_lines(out) < 2:
        time.sleep(0.2)
    assert proc.poll() is None, "the benchmark ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "benchmark.json").exists()
    kept = _journal_lines(out)
    assert kept >= 2
    again = subprocess.run([sys.executable, "-c", HCTRL, *args], env=child_env(), cwd=REPO, capture_output=True,
                           text=True, timeout=900)
    assert again.returncode == 2, again.stderr
    assert compared(out) == compared(reference)
    timing = json.loads((out / "timing.json").read_text())
    assert set(timing["total_s"]) >= {"hctrl_roundabout/replay/time-split", "report"}


@pytest.mark.slow
def test_the_same_benchmark_on_a_two_node_ray_cluster_writes_the_same_bytes(benchmark, dataset, short_episodes,
                                                                          tmp_path):
    _, _, _, reference = benchmark
    cluster = LoopbackCluster().start_in_background().started()
    try:
        out = tmp_path / "ray"
        proc = subprocess.run([sys.executable, "-c", HCTRL, *command(dataset, out, short_episodes, "--engine", "ray",
                                                                     "--address", cluster.address)],
                              env=child_env(), cwd=REPO, capture_output=True, text=True, timeout=900)
    finally:
        cluster.stop()
    assert proc.returncode == 2, proc.stderr
    assert compared(out) == compared(reference)


# --- bad input ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("args, message", [
    (["--dataset-dir", "{tmp}/none"], "{tmp}/none: dataset folder not found"),
    (["--maps", "DR_*"], "no map matches --maps 'DR_*' (maps there: hctrl_intersection, hctrl_roundabout)"),
    (["--agents", "replay,replay"], "agents: 'replay' given twice"),
    (["--agents", "recorded"], "agents: unknown mode 'recorded' (expected replay or reactive)"),
    (["--policies", "cilqr:3,nope"], "unknown policy"),
])
def test_bad_input_is_one_line_and_nothing_is_written(tmp_path, capsys, args, message):
    dataset = make_dataset(tmp_path / "dataset", broken=False)
    out = tmp_path / "out"
    base = ["benchmark", "--dataset-dir", str(dataset), "--out", str(out)]
    argv = [*base, *(a.replace("{tmp}", str(tmp_path)) for a in args)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hctrl: error: ") and err.count("\n") == 1
    assert message.replace("{tmp}", str(tmp_path)) in err
    assert not out.exists()


def test_a_hidden_map_is_left_out_unless_the_pattern_names_it(tmp_path):
    """The released dataset ships ``.TestScenarioForScripts`` (a map and a 100-frame recording for its own scripts):
    as in a shell, ``*`` does not match it, ``.*`` does."""
    from hctrl_sumo.eval.benchmark import find_maps

    (tmp_path / "maps").mkdir()
    for name in ("hctrl_roundabout", ".TestScenarioForScripts"):
        shutil.copy(REPO / "maps" / "hctrl_roundabout.osm", tmp_path / "maps" / f"{name}.osm")
        _cut(REPO / "scenarios" / "roundabout" / "vehicle_tracks_000.csv",
             tmp_path / "recorded_trackfiles" / name / "vehicle_tracks_000.csv", 100)
    assert find_maps(tmp_path) == (["hctrl_roundabout"], [])
    assert find_maps(tmp_path, ".*") == ([".TestScenarioForScripts"], [])
