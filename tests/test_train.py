"""Training: the run spec, checkpoints, resume after SIGKILL, evaluation callback, determinism, final files."""

from __future__ import annotations

import pytest

from hctrl_sumo.agents.runspec import RunSpec, load_run_spec, run_spec_toml
from hctrl_sumo.errors import SpecError


def test_default_run_toml_documents_the_dataclass_defaults():
    assert load_run_spec() == RunSpec()
    assert RunSpec().hidden_layers == (256, 256)


def test_partial_spec_keeps_defaults_and_round_trips(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[run]\nalgo = "dqn"\nhidden_layers = [64, 32]\nlearning_rate = 1e-3\n')
    spec = load_run_spec(p)
    assert (spec.algo, spec.hidden_layers, spec.learning_rate, spec.batch_size) == ("dqn", (64, 32), 1e-3, 64)
    q = tmp_path / "back.toml"
    q.write_text(run_spec_toml(spec))
    assert load_run_spec(q) == spec


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('algo = "ppo"', "s.toml: run.algo: expected one of ddqn, dqn, got 'ppo'"),
        ("batch_size = 0", "s.toml: run.batch_size: expected a positive value, got 0"),
        ("gamma = 1.5", "s.toml: run.gamma: expected a value <= 1.0, got 1.5"),
        ("hidden_layers = []", "s.toml: run.hidden_layers: expected at least one value"),
        ("learning_rat = 0.1", "s.toml: run: unknown key 'learning_rat'"),
        ("exploration_final_eps = 0.9\nexploration_initial_eps = 0.5", "must not exceed exploration_initial_eps"),
    ],
)
def test_bad_spec_names_file_and_key(tmp_path, body, message):
    p = tmp_path / "s.toml"
    p.write_text("[run]\n" + body + "\n")
    with pytest.raises(SpecError) as exc:
        load_run_spec(p)
    assert message in str(exc.value) and "\n" not in str(exc.value)
