"""The same command with the same seed writes the same result files, byte for byte, on the real environment."""

from __future__ import annotations

from hctrl_sumo.cli import main


def test_evaluation_twice_gives_identical_result_files(tmp_path):
    # 20 s episodes rather than the default 50 s, to keep the test short: each still runs up to 200 sub-steps of
    # planning and traffic
    config = tmp_path / "env.toml"
    config.write_text("duration = 20.0\n")
    outs = []
    for k in range(2):
        out = tmp_path / f"eval{k}"
        assert main(["evaluate", "--scenario", "intersection", "--policies", "cilqr:6,random,sumo", "--episodes", "2",
                     "--seed", "7", "--env-config", str(config), "--out", str(out), "--no-progress"]) == 0
        outs.append(out)
    for name in ("results.json", "results.csv", "results.md"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    journals = sorted(p.name for p in (outs[0] / "episodes").iterdir())
    assert journals == sorted(p.name for p in (outs[1] / "episodes").iterdir())
    for name in journals:
        assert (outs[0] / "episodes" / name).read_bytes() == (outs[1] / "episodes" / name).read_bytes(), name
